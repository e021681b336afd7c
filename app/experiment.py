"""Turn an env name, a preset and command-line overrides into a validated ``VTracePPOConfig``.

Everything here runs before Ray starts, so bad input fails in a second with one line naming the
field and its allowed values. ``--set`` overrides take ``key=value`` with a JSON (or bare string)
value; ``key`` is a training setting (``lr``, ``clip_param``, ...) or is prefixed ``env.``
(``env_config``), ``model.`` (RLModule ``model_config``), ``env_runners.`` or ``learners.``
(``learners.num_gpus_per_learner=1``).
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

import envs
from algorithms import VTracePPOConfig
from algorithms.transport.redis_queue import PASSWORD_ENV, split_password
from algorithms.vtrace_ppo.encoders import observation_layout
from app.placement import placement_settings
from app.presets import PRESETS, apply_layer, get_preset
from envs.user_envs import make as make_user_env
from envs.user_envs import register_user_env

SECTIONS = ("env", "model", "env_runners", "learners")
EXPERIMENT_FILE = "drover_experiment.json"  # written into every checkpoint directory


class UsageError(ValueError):
    """Bad command-line input: reported as one line, exit code 2."""


@dataclass
class Experiment:
    """The resolved settings of one training run."""

    env: str
    preset: str = "default"
    seed: int | None = None
    num_env_runners: int = 1
    num_envs_per_runner: int | None = None
    num_learners: int = 0
    placement: str = "any"
    sample_queue: str = "ray"
    redis_password_file: str | None = None
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    env_modules: tuple[str, ...] = ()  # imported first (they register env ids), here and in every runner
    config_layer: dict[str, Any] = field(default_factory=dict)  # a --config FILE.yaml, between preset and --set
    config_file: str | None = None

    def resolved(self) -> dict[str, Any]:
        """Settings in layers: the env's preset (or its space kind's defaults) → ``--config`` → ``--set``
        (what ``result.json`` records as ``config``)."""
        try:
            spaces = None
            if self.env not in PRESETS:
                env_config = {**self.config_layer.get("env_config", {}), **self.overrides.get("env", {})}
                spaces = env_spaces(self.env, tuple(self.env_modules), json.dumps(env_config, sort_keys=True))
            preset = get_preset(self.env, self.preset, spaces)
            if self.config_layer:
                apply_layer(preset, self.config_layer, f"--config {self.config_file}")
        except ValueError as err:
            raise UsageError(str(err).strip().splitlines()[0]) from None
        preset["env_config"].update(self.overrides.get("env", {}))
        preset["model"].update(self.overrides.get("model", {}))
        preset["env_runners"].update(self.overrides.get("env_runners", {}))
        preset.setdefault("learners", {}).update(self.overrides.get("learners", {}))
        preset["training"].update(self.overrides.get("training", {}))
        preset["env_runners"]["num_env_runners"] = self.num_env_runners
        if self.num_envs_per_runner is not None:
            preset["env_runners"]["num_envs_per_env_runner"] = self.num_envs_per_runner
        return {
            "env": self.env,
            "preset": self.preset,
            "seed": self.seed,
            "num_learners": self.num_learners,
            "placement": self.placement,
            "sample_queue": split_password(self.sample_queue)[0],
            "redis_password_file": self.redis_password_file,
            "env_modules": list(self.env_modules),
            **preset,
        }

    def worker_env_vars(self) -> dict[str, str]:
        """Environment variables Ray's workers need: the Redis password of a Redis transport."""
        if self.sample_queue != "ray" and os.environ.get(PASSWORD_ENV) and not self.redis_password_file:
            return {PASSWORD_ENV: os.environ[PASSWORD_ENV]}
        return {}

    def build_config(self) -> VTracePPOConfig:
        """A validated config; UsageError (one line) for anything wrong."""
        spec = self.resolved()
        try:
            placement = placement_settings(self.placement, self.num_learners)
        except ValueError as err:
            raise UsageError(str(err)) from None
        observation_space = check_env_config(self.env, spec["env_config"], tuple(self.env_modules))
        model = dict(spec["model"])
        if model.get("observation_layout") is None:  # where the images lie in the flat observation, if any
            normalized = bool(spec["training"].get("normalize_observations", False))
            model["observation_layout"] = observation_layout(observation_space, normalized)
        config = VTracePPOConfig().environment(self.env, env_config=spec["env_config"])
        try:
            config = config.env_runners(**spec["env_runners"], **placement["env_runners"])
        except TypeError as err:
            raise UsageError(f"--set env_runners.*: {_unexpected(err)}") from None
        except ValueError as err:  # RLlib's own checks, e.g. rollout_fragment_length
            raise UsageError(f"--set env_runners.*: {str(err).strip().splitlines()[0]}") from None
        queue, inline = split_password(self.sample_queue) if self.sample_queue != "ray" else ("ray", None)
        if inline:  # out of the config (checkpoints, Tune's param space): the processes get it from the env
            os.environ[PASSWORD_ENV] = inline
        try:
            config = config.training(
                **spec["training"], sample_queue=queue, redis_password_file=self.redis_password_file
            )
        except TypeError as err:
            raise UsageError(f"--set: unknown training setting {_unexpected(err)}") from None
        learners = {"num_learners": self.num_learners, **placement["learners"], **spec.get("learners", {})}
        check_gpus(learners)
        try:
            config = config.rl_module(model_config=model).learners(**learners)
        except TypeError as err:
            raise UsageError(f"--set learners.*: {_unexpected(err)}") from None
        if self.seed is not None:
            config = config.debugging(seed=self.seed)
        try:
            config.validate()
        except ValueError as err:
            raise UsageError(str(err).strip().splitlines()[0]) from None
        return config


def check_gpus(learners: dict[str, Any]) -> None:
    """UsageError when learners ask for GPUs on an embedded local Ray whose machine has none (a cluster,
    ``RAY_ADDRESS``, may have GPU nodes: Ray places the learners there)."""
    gpus = learners.get("num_gpus_per_learner") or 0
    if not isinstance(gpus, (int, float)) or gpus <= 0 or os.environ.get("RAY_ADDRESS"):
        return
    import torch

    if not torch.cuda.is_available():
        raise UsageError(
            f"learners.num_gpus_per_learner = {gpus}: this machine has no GPU and no RAY_ADDRESS cluster is set; "
            "allowed: 0 here"
        )


def _unexpected(err: TypeError) -> str:
    text = str(err)
    return text.split("argument", 1)[-1].strip() if "unexpected keyword" in text else text


def check_env_config(env: str, env_config: dict[str, Any], env_modules: tuple[str, ...] = ()) -> gym.Space:
    """Build the env once with ``env_config`` so that bad keys fail before Ray starts; its observation space."""
    try:
        if env in envs.ENTRY_POINTS:
            instance = envs.make_env(env, env_config)
        else:
            register_user_env(env, env_modules)
            instance = make_user_env(env, **env_config)
    except (ValueError, TypeError) as err:
        raise UsageError(str(err).strip().splitlines()[0]) from None
    try:
        return instance.observation_space
    finally:
        instance.close()


@functools.lru_cache(maxsize=16)
def env_spaces(env: str, env_modules: tuple[str, ...], env_config_json: str) -> tuple[gym.Space, gym.Space]:
    """The observation and action spaces of ``env`` (registered first: see ``envs.user_envs``)."""
    register_user_env(env, env_modules)
    try:
        instance = make_user_env(env, **json.loads(env_config_json))
    except TypeError as err:
        raise ValueError(f"--env {env!r}: {str(err).splitlines()[0]}") from None
    try:
        return instance.observation_space, instance.action_space
    finally:
        instance.close()


def load_config_file(path: str) -> dict[str, Any]:
    """A ``--config FILE.yaml`` layer; UsageError (one line) when it cannot be read or is not a mapping."""
    import yaml  # type: ignore[import-untyped, unused-ignore]

    try:
        layer = yaml.safe_load(Path(path).read_text())
    except OSError as err:
        raise UsageError(f"--config {path!r}: {err.strerror}") from None
    except yaml.YAMLError as err:
        raise UsageError(f"--config {path!r}: not YAML ({str(err).splitlines()[0]})") from None
    if not isinstance(layer, dict):
        raise UsageError(f"--config {path!r}: expected a mapping of the preset keys, got {type(layer).__name__}")
    return layer


def parse_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """``["lr=1e-4", "env.friction=[0.5,1]"]`` → ``{"training": {"lr": 1e-4}, "env": {"friction": [0.5, 1]}}``."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UsageError(
                f"--set {item!r}: expected key=value (e.g. lr=1e-4, env.friction=0.8, model.activation=tanh)"
            )
        section, dot, name = key.partition(".")
        if dot and section in SECTIONS:
            target, key = section, name
        elif dot:
            raise UsageError(f"--set {item!r}: prefix {section!r}; allowed prefixes: {', '.join(SECTIONS)} or none")
        else:
            target = "training"
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.setdefault(target, {})[key] = value
    return out
