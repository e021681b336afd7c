"""Observation-filter statistics cross the wire as plain arrays; RLlib's pickle-capable text never does."""

from __future__ import annotations

import os

import numpy as np
import pytest
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.utils.filter import RunningStat

from algorithms.transport.connector_state import from_wire, to_wire
from algorithms.transport.runner_spec import runner_spec
from algorithms.transport.trajectory_codec import CodecError, decode_weights, encode_weights
from app.experiment import Experiment

TINY = {"actor_hiddens": [8], "critic_hiddens": [8]}


@pytest.fixture(scope="module")
def filtered_runner_state():
    config = Experiment(
        env="Pendulum-v1", overrides={"model": TINY, "training": {"normalize_observations": True}}
    ).build_config()
    runner = SingleAgentEnvRunner(config=config)
    try:
        runner.sample()
        yield config, runner.get_state(components=["env_to_module_connector"])["env_to_module_connector"]
    finally:
        runner.stop()


def _stats(state) -> list[tuple[int, str]]:
    out = []

    def walk(x):
        if isinstance(x, dict) and "mean_array" in x:
            out.append((x["num_pushes"], str(RunningStat.from_state(x).mean)))
        elif isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, (list, tuple)):
            for v in x:
                walk(v)

    walk(state)
    return out


def test_real_filter_statistics_round_trip_as_arrays(filtered_runner_state):
    config, state = filtered_runner_state
    wire = to_wire(state)
    assert _stats(state) and "base64" not in repr(wire)  # arrays, not RLlib's text
    message = decode_weights(encode_weights(1, {}, {"env_to_module_connector": wire}, runner_spec(config)))
    assert _stats(message["connectors"]["env_to_module_connector"]) == _stats(state)


class _Payload:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.makedirs, (self.marker,)


def test_rllib_text_in_a_statistic_is_refused_before_it_can_unpickle(filtered_runner_state, tmp_path):
    """RLlib's own loader runs the pickle inside such text (shown first); the weights decoder refuses it."""
    config, state = filtered_runner_state
    marker = tmp_path / "ran"
    evil = RunningStat((3,)).to_state()
    import base64
    import io
    import zlib

    buf = io.BytesIO()
    np.save(buf, np.array([_Payload(str(marker))], dtype=object), allow_pickle=True)
    evil["mean_array"] = base64.b64encode(zlib.compress(buf.getvalue())).decode("ascii")
    with pytest.raises(Exception):  # noqa: B017  (RLlib fails after running the payload)
        RunningStat.from_state(evil)
    assert marker.exists()
    os.rmdir(marker)

    connectors = {"env_to_module_connector": {"x": {"running_stats": [evil]}}}
    with pytest.raises(CodecError, match="float arrays"):
        decode_weights(encode_weights(1, {}, connectors, runner_spec(config)))
    assert not marker.exists()


@pytest.mark.parametrize(
    "change,match",
    [
        ({"mean_array": np.array([np.nan, 0.0, 0.0])}, "not finite"),
        ({"mean_array": np.zeros(4)}, "unequal shapes"),
        ({"num_pushes": -1}, "counts"),
        ({"mean_array": np.zeros(3, np.int64)}, "float arrays"),
    ],
)
def test_bad_statistics_are_refused(change, match):
    stat = {"num_pushes": 1, "num_pushes_delta": 0, **{k: np.zeros(3) for k in ("mean_array", "mean_delta_array")}}
    stat.update({k: np.zeros(3) for k in ("sum_sq_diff_array", "sum_sq_diff_delta_array")})
    with pytest.raises(ValueError, match=match):
        from_wire({"s": {**stat, **change}})
    assert isinstance(from_wire({"s": stat})["s"]["mean_array"], str)  # RLlib's format, written here


def test_long_strings_are_refused():
    with pytest.raises(ValueError, match="string of"):
        from_wire({"x": "a" * 1000})
