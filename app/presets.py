"""Experiment presets: VTracePPO settings per environment, and defaults by space kind for the rest.

A preset holds ``env_config`` (passed to the env), ``env_runners`` and ``training`` keyword arguments
(``VTracePPOConfig.env_runners`` / ``.training``), ``model`` (the RLModule's ``model_config``) and
``stop_timesteps`` (the default budget). Pick one with ``--preset NAME``; ``default`` is used otherwise.

An env without presets (any gymnasium id or ``module:Class`` a user brings) starts from the defaults of
its space kind (:data:`KIND_DEFAULTS`): ``discrete`` (Discrete or MultiDiscrete actions) or ``continuous`` (a Box
action space, or a Dict/Tuple of Box and Discrete); with images in the observation
(``algorithms.vtrace_ppo.encoders.image_shape``) the :data:`IMAGE_LAYER` goes on top. Settings then
resolve in layers: kind default or named preset → ``--config FILE.yaml`` (the same keys as a preset) → ``--set``.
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
            # τ = 0.3: π_prox an EWMA of the policy (docs/benchmarks.md#cartpole-holding-the-return)
            "training": {
                "lr": 3e-4,
                "train_batch_size_per_learner": 512,
                "num_epochs": 4,
                "minibatch_size": 128,
                "tau": 0.3,
            },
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
# Camera + ego alone (no lidar): the 4 × 64 × 64 top-down stack through the Nature CNN; pixels are in
# [0, 1] and ego's entries within a few units, so no observation filter (16k per-pixel statistics).
PRESETS["Driving-v0"]["camera"] = copy.deepcopy(PRESETS["Driving-v0"]["default"])
PRESETS["Driving-v0"]["camera"]["env_config"].update({"camera": True, "lidar": False})
PRESETS["Driving-v0"]["camera"]["training"]["normalize_observations"] = False
PRESETS["Driving-v0"]["camera"]["model"] = {"actor_hiddens": [256], "critic_hiddens": [256]}
# The lidar preset only (the two above were measured without): the braking and crossing demands in
# ``ego`` (the deceleration to stop behind what is in the ego's path, or about to enter it, over the
# road's limit; envs/driving_sensors.py) and kickstarting from the IDM/MOBIL driver, λ_KS = 10 to 0.4M
# env steps, then down to 0.5 at 1M (algorithms/vtrace_ppo/kickstarting.py).
# docs/benchmarks.md#driving-v0-against-the-reference-driver has the runs that chose them.
PRESETS["Driving-v0"]["default"]["env_config"].update(
    {"teacher": "idm", "braking_demand": True, "crossing_demand": True}
)
PRESETS["Driving-v0"]["default"]["training"]["kickstart_coeff"] = [[0, 10.0], [400_000, 10.0], [1_000_000, 0.5]]


SECTIONS = ("env_config", "env_runners", "training", "model", "learners")

# Defaults for envs without a preset, by the kind of their spaces.
KIND_DEFAULTS: dict[str, Preset] = {
    "discrete": {**copy.deepcopy(PRESETS["CartPole-v1"]["default"]), "stop_timesteps": 1_000_000},
    "continuous": _control_preset({}, lr=3e-4, gamma=0.99, stop_timesteps=1_000_000, num_envs=8),
}
# On top of the Spider/Driving presets' shape: PPO's minibatches (V-trace targets once per batch, then 8
# passes over 8 minibatches of 256 single steps shuffled across the batch) and the adaptive KL penalty
# β KL(μ ‖ π_θ), β ×1.5 above 2 × kl_target and ÷1.5 below half of it. The penalty bounds the update in
# KL terms: with no entropy bonus σ shrinks, and a fixed learning rate's step in the action means moves
# π_θ / π_prox as δ / σ. γ = 0.995, a horizon 1 / (1 − γ) of 200 steps: Σ_t γ^t r_t under γ = 0.99 (100
# steps) barely tells a fast gait that falls after two horizons from a steady one that lasts the episode.
# SiLU units (x σ(x)) in both MLPs in place of ReLU. docs/benchmarks.md#learning has what each setting
# was worth on Hopper and Ant.
KIND_DEFAULTS["continuous"]["training"].update(
    {
        "gamma": 0.995,
        "num_epochs": 8,
        "minibatch_size": 256,
        "shuffle_batch_per_epoch": True,
        "use_kl_loss": True,
        "kl_target": 0.05,
    }
)
KIND_DEFAULTS["continuous"]["model"]["activation"] = "silu"

# On top of the kind's defaults when the observation holds images: pixels enter the CNN scaled to [0, 1]
# (uint8 ÷ 255) rather than standardised per pixel by the observation filter, and the MLP after the
# encoder is one 256-unit layer (the Nature-CNN's 512 features already are the torso).
IMAGE_LAYER: Preset = {
    "training": {"normalize_observations": False},
    "model": {"actor_hiddens": [256], "critic_hiddens": [256]},
}


def space_kind(observation_space: Any, action_space: Any) -> str:
    """``discrete`` or ``continuous``; ValueError (one line) for spaces VTracePPO's module cannot take."""
    import gymnasium as gym

    def leaves(space: Any) -> list[Any]:
        if isinstance(space, gym.spaces.Dict):
            return [x for s in space.spaces.values() for x in leaves(s)]
        if isinstance(space, gym.spaces.Tuple):
            return [x for s in space.spaces for x in leaves(s)]
        return [space]

    for leaf in leaves(observation_space):
        if not isinstance(
            leaf, (gym.spaces.Box, gym.spaces.Discrete, gym.spaces.MultiDiscrete, gym.spaces.MultiBinary)
        ):
            raise ValueError(
                f"observation space {leaf}; allowed: Box, Discrete, MultiDiscrete, MultiBinary, or Dict/Tuple of those"
            )
    actions = leaves(action_space)
    discrete = (gym.spaces.Discrete, gym.spaces.MultiDiscrete)
    for leaf in actions:
        if not (
            isinstance(leaf, gym.spaces.Discrete)
            or (isinstance(leaf, gym.spaces.MultiDiscrete) and len(leaf.shape) == 1 and not leaf.start.any())
            or (isinstance(leaf, gym.spaces.Box) and len(leaf.shape) == 1)
        ):
            raise ValueError(
                f"action space {leaf}; allowed: Discrete, MultiDiscrete (1-D, from 0), 1-D Box, or Dict/Tuple of those"
            )
    return "discrete" if all(isinstance(a, discrete) for a in actions) else "continuous"


def has_images(observation_space: Any) -> bool:
    """Whether any leaf of the observation is an image (``encoders.image_shape``)."""
    from algorithms.vtrace_ppo.encoders import observation_layout

    return observation_layout(observation_space, normalized=False) is not None


def get_preset(env: str, name: str = "default", spaces: tuple[Any, Any] | None = None) -> Preset:
    """A deep copy of preset ``name`` for ``env``; for an env without presets, the defaults of its space
    kind (``spaces`` = its observation and action spaces). ValueError naming the allowed values otherwise."""
    if env not in PRESETS:
        if name != "default":
            raise ValueError(f"--preset {name!r} for {env}: it has no presets; allowed values: default")
        if spaces is None:
            raise ValueError(f"--env {env!r}: no preset, and its spaces are unknown")
        preset = copy.deepcopy(KIND_DEFAULTS[space_kind(*spaces)])
        if has_images(spaces[0]):
            apply_layer(preset, copy.deepcopy(IMAGE_LAYER), "image defaults")
        return preset
    if name not in PRESETS[env]:
        raise ValueError(f"--preset {name!r} for {env}; allowed values: {', '.join(PRESETS[env])}")
    return copy.deepcopy(PRESETS[env][name])


def apply_layer(preset: Preset, layer: dict[str, Any], where: str) -> None:
    """Update ``preset`` in place with ``layer`` (a ``--config`` file: the same keys as a preset)."""
    unknown = sorted(set(layer) - set(SECTIONS) - {"stop_timesteps"})
    if unknown:
        allowed = ", ".join((*SECTIONS, "stop_timesteps"))
        raise ValueError(f"{where}: unknown key {unknown[0]!r}; allowed keys: {allowed}")
    for section in SECTIONS:
        if section in layer:
            if not isinstance(layer[section], dict):
                raise ValueError(f"{where}: {section} must be a mapping, got {type(layer[section]).__name__}")
            preset.setdefault(section, {}).update(layer[section])
    if "stop_timesteps" in layer:
        preset["stop_timesteps"] = layer["stop_timesteps"]
