"""Experiment presets: tuned VTracePPO settings per environment.

A preset holds ``env_config`` (passed to the env), ``env_runners`` and ``training`` keyword arguments
(``VTracePPOConfig.env_runners`` / ``.training``), ``model`` (the RLModule's ``model_config``) and
``stop_timesteps`` (the default budget). Pick one with ``--preset NAME``; ``default`` is used otherwise.
"""

from __future__ import annotations

import copy
from typing import Any

Preset = dict[str, Any]

_SMALL_MLP = {"actor_hiddens": [64, 64], "critic_hiddens": [64, 64]}


def _control_preset(env_config: dict[str, Any], lr: float, gamma: float, stop_timesteps: int, num_envs: int) -> Preset:
    """The shared shape of the Spider and Driving presets: ``num_envs`` envs per runner, 64-step
    rollouts, 2048-step batches cut into 4 minibatches of 512 steps (whole 64-step rows), 4 passes."""
    return {
        "env_config": env_config,
        "env_runners": {"num_envs_per_env_runner": num_envs, "rollout_fragment_length": 64},
        "training": {
            "lr": lr,
            "gamma": gamma,
            "minibatch_size": 512,
            "lambda_": 0.95,
            "train_batch_size_per_learner": 2048,
            "num_epochs": 4,
            "normalize_observations": True,
        },
        "model": {"actor_hiddens": [128, 128], "critic_hiddens": [128, 128]},
        "stop_timesteps": stop_timesteps,
    }


PRESETS: dict[str, dict[str, Preset]] = {
    "CartPole-v1": {
        "default": {
            "env_config": {},
            "env_runners": {"num_envs_per_env_runner": 8, "rollout_fragment_length": 32},
            "training": {"lr": 3e-4, "train_batch_size_per_learner": 512, "num_epochs": 4, "minibatch_size": 128},
            "model": _SMALL_MLP,
            "stop_timesteps": 300_000,
        },
    },
    "Pendulum-v1": {
        "default": {
            "env_config": {},
            "env_runners": {"num_envs_per_env_runner": 16, "rollout_fragment_length": 32},
            "training": {
                "lr": 1e-3,
                "gamma": 0.95,
                "lambda_": 0.95,
                "train_batch_size_per_learner": 1024,
                "num_epochs": 4,
            },
            "model": _SMALL_MLP,
            "stop_timesteps": 500_000,
        },
    },
    "Spider-v0": {
        # 50 Hz control (4 physics steps per action, as MuJoCo locomotion benchmarks use 20–67 Hz),
        # 15 s episodes; γ = 0.99 is a 2 s horizon at 50 Hz.
        "default": _control_preset(
            {"ctrl_cost_weight": 0.01, "frame_skip": 4, "max_episode_steps": 750},
            lr=2e-4,
            gamma=0.99,
            stop_timesteps=5_000_000,
            num_envs=32,
        )
    },
    "Driving-v0": {"default": _control_preset({}, lr=3e-4, gamma=0.99, stop_timesteps=2_000_000, num_envs=8)},
}


# Spider: a 32 × 64 fragment is one whole batch, so a second queued sample request lets the runner go on
# sampling while the driver collects the first, without raising the policy lag. With two fragments per
# batch (CartPole) it raised the lag and the env steps to a return of 450, so the default stays at one
# request (docs/performance-notes.md has the figures).
PRESETS["Spider-v0"]["default"]["env_runners"]["max_requests_in_flight_per_env_runner"] = 2
PRESETS["Driving-v0"]["discrete-controls"] = copy.deepcopy(PRESETS["Driving-v0"]["default"])
PRESETS["Driving-v0"]["discrete-controls"]["env_config"]["discrete_controls"] = True


def get_preset(env: str, name: str = "default") -> Preset:
    """A deep copy of preset ``name`` for ``env``; ValueError naming the allowed values otherwise."""
    if env not in PRESETS:
        raise ValueError(f"--env {env!r}; allowed values: {', '.join(PRESETS)}")
    if name not in PRESETS[env]:
        raise ValueError(f"--preset {name!r} for {env}; allowed values: {', '.join(PRESETS[env])}")
    return copy.deepcopy(PRESETS[env][name])
