"""Briefly trained checkpoints of one env per space kind, shared by the export and serve tests."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest

import tests.envs.toy_envs  # noqa: F401  (registers CopyDigits-v0 for real_observations)
from app.experiment import Experiment
from app.train import save_checkpoint

TINY = {"actor_hiddens": [32, 32], "critic_hiddens": [16]}
CASES = {
    # Box observations and actions, with the observation filter.
    "box": ("Pendulum-v1", {}, {"normalize_observations": True}),
    # Discrete actions.
    "discrete": ("CartPole-v1", {}, {}),
    # Dict observations with a camera image (through a CNN) and the filter, Dict actions (Box controls +
    # Discrete turn signal), the controls' means bounded (`bound_mean`: tanh on part of the actor's output).
    "dict": (
        "Driving-v0",
        {"camera": True, "camera_size": 16, "camera_stack": 2, "discrete_controls": True, "duration_s": 5.0},
        {"normalize_observations": True},
    ),
    # MultiDiscrete observations (one-hot per component) and actions (one Categorical per component).
    "multi_discrete": ("CopyDigits-v0", {}, {}),
}
ENV_MODULES = {"multi_discrete": ("tests.envs.toy_envs",)}
PRESET = {"dict": "discrete-controls"}  # the default Driving preset's teacher needs Box actions
MODELS = {"dict": {**TINY, "conv_filters": [[4, 4, 2], [8, 3, 1]], "conv_out": 16, "bound_mean": True}}


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory, ray_local) -> dict[str, Path]:
    """One briefly trained checkpoint per case (the filter has statistics, the weights moved); for "box"
    also "box_next", the same run one iteration on (two checkpoints of one run, as ``drover average``
    takes)."""
    out = {}
    for case, (env, env_config, training) in CASES.items():
        overrides = {"env": env_config, "model": MODELS.get(case, TINY), "training": training}
        experiment = Experiment(
            env=env,
            preset=PRESET.get(case, "default"),
            seed=0,
            num_envs_per_runner=4,
            overrides=overrides,
            env_modules=ENV_MODULES.get(case, ()),
        )
        algo = experiment.build_config().build_algo()
        try:
            algo.train()
            path = tmp_path_factory.mktemp(case) / "checkpoints" / "final"
            out[case] = Path(save_checkpoint(algo, experiment, path))
            if case == "box":
                algo.train()
                out["box_next"] = Path(save_checkpoint(algo, experiment, path.parent / "next"))
        finally:
            algo.stop()
    return out


def real_observations(env_name: str, env_config: dict, n: int) -> list:
    """``n`` observations of the env under random actions (episodes reset as they end)."""
    env = gym.make(env_name, **env_config)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    observations = []
    while len(observations) < n:
        observations.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return observations
