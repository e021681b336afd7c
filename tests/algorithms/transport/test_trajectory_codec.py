"""The Redis wire format: real episodes survive a round trip; anything else is rejected by reason."""

from __future__ import annotations

import pickle

import msgpack
import numpy as np
import pytest
import tree
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

from algorithms.transport.runner_spec import runner_spec
from algorithms.transport.trajectory_codec import (
    TRAJECTORIES,
    CodecError,
    EpisodeSpec,
    decode_episodes,
    decode_weights,
    encode_episodes,
    encode_weights,
    pack,
    unpack,
)
from app.experiment import Experiment

TINY = {"actor_hiddens": [16], "critic_hiddens": [16]}


@pytest.mark.parametrize(
    "env,preset,overrides",
    [("CartPole-v1", "default", {}), ("Driving-v0", "discrete-controls", {"env": {"duration_s": 3.0}})],
)
def test_sampled_episodes_round_trip(env, preset, overrides):
    config = Experiment(env=env, preset=preset, overrides={**overrides, "model": TINY}).build_config()
    runner = SingleAgentEnvRunner(config=config)
    try:
        runner.sample()
        episodes = runner.sample()  # second call: chunks with a lookback step, some episodes ended
        spec = EpisodeSpec.from_spaces(*runner.get_spaces()[DEFAULT_MODULE_ID])
    finally:
        runner.stop()
    header, back = decode_episodes(encode_episodes(episodes, weights_version=7, source="test"), spec=spec)
    assert header == {"weights_version": 7, "source": "test"} and len(back) == len(episodes)
    for a, b in zip(episodes, back, strict=True):
        assert (len(a), a.t_started, a.t, a.is_terminated, a.is_truncated) == (
            len(b),
            b.t_started,
            b.t,
            b.is_terminated,
            b.is_truncated,
        )
        assert a.observations.lookback == b.observations.lookback
        np.testing.assert_array_equal(a.get_observations(slice(None)), b.get_observations(slice(None)))
        np.testing.assert_array_equal(a.get_rewards(slice(None)), b.get_rewards(slice(None)))
        tree.map_structure(np.testing.assert_array_equal, a.get_actions(slice(None)), b.get_actions(slice(None)))
        for key in a.extra_model_outputs:
            tree.map_structure(
                np.testing.assert_array_equal,
                a.get_extra_model_outputs(key, slice(None)),
                b.get_extra_model_outputs(key, slice(None)),
            )


def test_weights_round_trip_keeps_arrays_and_tuples():
    module = {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}
    connectors = {"filter": {"shape": (4,), "clip_by_value": 10.0}}
    experiment = runner_spec(Experiment(env="CartPole-v1").build_config())
    message = decode_weights(encode_weights(3, module, connectors, experiment))
    np.testing.assert_array_equal(message["module"]["w"], module["w"])
    assert message["module"]["w"].dtype == np.float32 and message["connectors"]["filter"]["shape"] == (4,)
    assert message["weights_version"] == 3 and message["experiment"]["env"] == "CartPole-v1"


@pytest.mark.parametrize(
    "change",
    [
        {"env": 7},
        {"num_envs_per_env_runner": 10**6},
        {"rollout_fragment_length": 0},
        {"training": {"gamma": 2.0, "normalize_observations": False}},
        {"env_config": {"x": b"bytes"}},
        {"extra": 1},
    ],
)
def test_weights_with_a_bad_experiment_section_are_rejected(change):
    experiment = {**runner_spec(Experiment(env="CartPole-v1").build_config()), **change}
    with pytest.raises(CodecError, match="experiment") as err:
        decode_weights(encode_weights(3, {}, {}, experiment))
    assert err.value.reason == "malformed"


def _array_ext(dtype: str, shape: list[int], buffer: bytes) -> msgpack.ExtType:
    return msgpack.ExtType(1, msgpack.packb([dtype, shape, buffer]))


@pytest.mark.parametrize(
    "payload,reason",
    [
        (b"\xc1garbage", "malformed"),
        (pickle.dumps({"schema": TRAJECTORIES, "version": 1}), "malformed"),  # never unpickled
        (msgpack.packb({"schema": "other", "version": 1}), "malformed"),
        (msgpack.packb({"schema": TRAJECTORIES, "version": 2, "episodes": []}), "wrong_version"),
        (msgpack.packb({"schema": TRAJECTORIES, "version": 1, "x": _array_ext("|O", [1], b"12345678")}), "malformed"),
        (msgpack.packb({"schema": TRAJECTORIES, "version": 1, "x": _array_ext("<f4", [3], b"1234")}), "malformed"),
        (msgpack.packb({"schema": TRAJECTORIES, "version": 1, "episodes": [{"observations": 1}]}), "malformed"),
        (pack(TRAJECTORIES, {"episodes": [], "pad": np.zeros(300_000, np.float32)}), "oversized"),
    ],
)
def test_bad_payloads_are_rejected_with_a_reason(payload, reason):
    with pytest.raises(CodecError) as err:
        decode_episodes(payload, max_bytes=1_000_000)
    assert err.value.reason == reason


def test_object_arrays_cannot_be_sent():
    with pytest.raises(TypeError, match="cannot be sent"):
        pack(TRAJECTORIES, {"x": np.array([object()])})
    assert unpack(pack(TRAJECTORIES, {"x": (1, 2)}), TRAJECTORIES)["x"] == (1, 2)
