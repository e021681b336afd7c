"""ExportedPolicySampler on CartPole-v1 (no Ray cluster, no Redis): episode chunks of at most
``rollout_fragment_length`` steps per env, with the behaviour log-probabilities, distribution inputs and
normalised observations of the stochastic export, that travel through the trajectory codec."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from app.policy.export import sidecar, sidecar_path, write_graph
from app.policy.exported_sampler import ExportedPolicySampler
from app.policy.graph import ObsFilter, PolicyGraph
from app.policy.onnx_policy import OnnxPolicy

ENV = "CartPole-v1"
T = 16
NUM_ENVS = 2
WEIGHTS_SEQ_NO = 7


def _export(out: Path, deterministic: bool) -> Path:
    """A CartPole graph with a small random actor and a frozen observation filter, written as
    ``drover export`` writes it (ONNX plus its ``drover.policy`` sidecar), without a checkpoint."""
    torch.manual_seed(0)
    actor = nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Linear(16, 2))
    env = gym.make(ENV)
    obs_filter = ObsFilter(np.array([0.1, -0.2, 0.01, 0.3]), np.array([0.5, 1.5, 0.1, 2.0]), clip=10.0)
    graph = PolicyGraph(
        actor, None, env.observation_space, env.action_space, obs_filter, deterministic=deterministic
    ).eval()
    env.close()
    write_graph(graph, "onnx", out)
    spec = sidecar(graph, "onnx", out, {"env": ENV, "env_config": {}}, None)
    spec["weights_seq_no"] = WEIGHTS_SEQ_NO  # as a checkpoint's learner state would give it
    sidecar_path(out).write_text(json.dumps(spec))
    return out


@pytest.fixture(scope="module")
def stochastic(tmp_path_factory) -> Path:
    return _export(tmp_path_factory.mktemp("stochastic") / "policy.onnx", deterministic=False)


class _Recorder(gym.Wrapper):
    """Records the raw observations an env hands out and the action taken after each (None: reset)."""

    def __init__(self, env: gym.Env, first_obs: np.ndarray) -> None:
        super().__init__(env)
        self.obs: list[np.ndarray] = [np.asarray(first_obs)]
        self.actions: list[int | None] = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.actions.append(None)
        self.obs.append(np.asarray(obs))
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        self.actions.append(int(action))
        self.obs.append(np.asarray(out[0]))
        return out


def _log_softmax(x: np.ndarray) -> np.ndarray:
    x = x - x.max(axis=-1, keepdims=True)
    return x - np.log(np.exp(x).sum(axis=-1, keepdims=True))


def test_sampler_episodes_carry_the_exports_outputs_and_travel_through_the_codec(stochastic):
    from ray.rllib.core.columns import Columns
    from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO as SEQ_NO

    from algorithms.transport.trajectory_codec import decode_episodes, encode_episodes

    sampler = ExportedPolicySampler(stochastic, NUM_ENVS, T, seed=0)
    recorders = [_Recorder(env, raw) for env, raw in zip(sampler.envs, sampler.raw, strict=True)]
    sampler.envs = list(recorders)
    policy = OnnxPolicy(stochastic)
    try:
        calls = [sampler.sample() for _ in range(6)]
    finally:
        sampler.stop()

    # The export's `observation` output for every raw observation each env handed out, in order.
    streams = [policy.run(policy.batch_inputs(r.obs), deterministic=True)["observation"] for r in recorders]
    # ... which is the frozen filter applied to the raw observation.
    mean, std = np.array([0.1, -0.2, 0.01, 0.3]), np.array([0.5, 1.5, 0.1, 2.0])
    for r, stream in zip(recorders, streams, strict=True):
        assert np.allclose(stream, np.clip((np.stack(r.obs) - mean) / (std + 1e-8), -10, 10), atol=1e-5)

    terminated = 0
    for episodes in calls:
        assert episodes
        steps_per_env = [0] * NUM_ENVS
        for ep in episodes:
            assert ep.is_numpy and 0 < len(ep) <= T
            obs = ep.get_observations()
            actions = ep.get_actions()
            assert obs.dtype == np.float32 and obs.shape == (len(ep) + 1, 4)
            # The observations are the export's outputs for one env's consecutive raw observations, and
            # the actions are the ones that env was stepped with.
            where = [
                (i, int(k))
                for i, stream in enumerate(streams)
                for k in np.flatnonzero(np.abs(stream - obs[0]).max(axis=1) < 1e-6)
            ]
            assert len(where) == 1, where
            i, k = where[0]
            assert np.allclose(obs, streams[i][k : k + len(ep) + 1], atol=1e-6)
            assert recorders[i].actions[k : k + len(ep)] == actions.tolist()
            steps_per_env[i] += len(ep)
            # V-trace's behaviour log-probability of the taken action under the behaviour distribution.
            logp = ep.get_extra_model_outputs(Columns.ACTION_LOGP)
            dist_inputs = ep.get_extra_model_outputs(Columns.ACTION_DIST_INPUTS)
            assert dist_inputs.shape == (len(ep), 2)
            expected = np.take_along_axis(_log_softmax(dist_inputs), actions[:, None], axis=1)[:, 0]
            assert np.allclose(logp, expected, atol=1e-5)
            assert np.all(ep.get_extra_model_outputs(SEQ_NO) == WEIGHTS_SEQ_NO)
            terminated += ep.is_terminated

        assert all(n <= T for n in steps_per_env), steps_per_env

        header, decoded = decode_episodes(encode_episodes(episodes, WEIGHTS_SEQ_NO, "test"))
        assert header == {"weights_version": WEIGHTS_SEQ_NO, "source": "test"}
        assert len(decoded) == len(episodes)
        for a, b in zip(episodes, decoded, strict=True):
            assert (b.id_, b.t_started, len(b)) == (a.id_, a.t_started, len(a))
            assert (b.is_terminated, b.is_truncated) == (a.is_terminated, a.is_truncated)
            assert np.array_equal(b.get_observations(), a.get_observations())
            assert np.array_equal(b.get_actions(), a.get_actions())
            assert np.array_equal(b.get_rewards(), a.get_rewards())
            for key in (Columns.ACTION_LOGP, Columns.ACTION_DIST_INPUTS, SEQ_NO):
                assert np.array_equal(b.get_extra_model_outputs(key), a.get_extra_model_outputs(key))
    assert terminated > 0  # episodes ended (and new ones started) during the run
    assert np.isfinite(sampler.get_metrics()["episode_return_mean"])


def test_sampler_refuses_a_deterministic_export(tmp_path):
    out = _export(tmp_path / "policy.onnx", deterministic=True)
    with pytest.raises(ValueError, match="--stochastic"):
        ExportedPolicySampler(out, NUM_ENVS, T)
