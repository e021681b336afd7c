"""Drover's environments, registered by name on import.

``gymnasium.make("Spider-v0")`` / ``gymnasium.make("Driving-v0")`` work after ``import envs``; the same
names are registered with Ray's registry, so remote EnvRunners build them from the name alone and
``env_config`` overrides reach the constructor (unknown keys raise ``ValueError`` naming the key).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.rendering import configure_gl_backend

configure_gl_backend()

ENTRY_POINTS = {
    "Spider-v0": "envs.spider:SpiderEnv",
    "Driving-v0": "envs.driving:DrivingEnv",
}


def make_env(name: str, config: dict[str, Any] | None = None) -> gym.Env:
    """Build a Drover env by name with ``config`` overrides (the creator given to Ray's registry)."""
    if name not in ENTRY_POINTS:
        raise ValueError(f"unknown env {name!r}; allowed values: {', '.join(ENTRY_POINTS)}")
    return gym.make(name, **dict(config or {}))


def _register_gymnasium() -> None:
    for name, entry_point in ENTRY_POINTS.items():
        if name not in gym.registry:
            gym.register(name, entry_point=entry_point, disable_env_checker=True)


def _ray_creator(name: str):
    def creator(env_config: dict[str, Any]) -> gym.Env:
        return make_env(name, dict(env_config))

    return creator


def register_with_ray() -> None:
    """Register the envs with Ray Tune's registry (idempotent; a no-op where Ray is not installed)."""
    try:
        from ray.tune.registry import register_env
    except ImportError:
        return
    for name in ENTRY_POINTS:
        register_env(name, _ray_creator(name))


_register_gymnasium()
register_with_ray()
