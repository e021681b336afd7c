"""Environments users bring: any gymnasium id, a ``module:attr`` entry point, ids a module registers.

``register_user_env(spec, env_modules)`` makes ``gymnasium.make(spec)`` work in this process and gives Ray's
registry a creator for it, so that every env runner (remote nodes and ``ray job submit`` jobs included)
builds the same env from the name alone:

- ``spec`` in gymnasium's registry (``Hopper-v5``, ``CartPole-v1``, Drover's ``Spider-v0``), also after
  importing the packages in :data:`ENV_PACKAGES` (``highway-fast-v0``: ``highway_env``) or the user's
  ``env_modules`` (``--env-module mypkg.envs``, which register ids on import);
- ``spec`` = ``module:attr``: a ``gymnasium.Env`` subclass (built as ``attr(**env_config)``) or a creator
  function (called as ``attr(env_config)``), registered with gymnasium as ``module/attr`` (:func:`gym_id`;
  ``gymnasium.make`` reads ``module:id`` as "import module, make id"). Build envs with :func:`make`.

An unknown id is a ``ValueError`` (one line) naming the closest registered ids.
"""

from __future__ import annotations

import difflib
import functools
import importlib
from typing import Any

import gymnasium as gym

# Packages that register gymnasium ids on import, tried when an id is not found.
ENV_PACKAGES = ("highway_env",)


def import_env_modules(modules: tuple[str, ...] | list[str]) -> None:
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise ValueError(f"--env-module {name!r}: cannot import it ({err})") from None


def gym_id(spec: str) -> str:
    """The gymnasium id of an env spec: ``pkg.module:attr`` → ``pkg-module/attr`` (gymnasium's namespace
    takes no dots; no Python module name has a dash, so the mapping is one-to-one), any other id unchanged."""
    if ":" not in spec:
        return spec
    module, attr = spec.split(":", 1)
    return f"{module.replace('.', '-')}/{attr}"


def make(spec: str, **kwargs: Any) -> gym.Env:
    """``gymnasium.make`` for an env spec (call :func:`ensure_registered` first)."""
    return gym.make(gym_id(spec), **kwargs)


def _registered(spec: str) -> bool:
    return gym_id(spec) in gym.registry


def _import_packages_for(spec: str) -> None:
    """Import :data:`ENV_PACKAGES` until ``spec`` is registered."""
    for package in ENV_PACKAGES:
        if _registered(spec):
            return
        try:
            importlib.import_module(package)
        except ImportError:
            continue


class _CreatorEntryPoint:
    """gymnasium entry point around a creator ``fn(env_config)``: ``gym.make(id, **kw)`` → ``fn(kw)``."""

    def __init__(self, fn: Any) -> None:
        self.fn = fn

    def __call__(self, **kwargs: Any) -> gym.Env:
        env = self.fn(dict(kwargs))
        if not isinstance(env, gym.Env):
            raise ValueError(f"env creator returned {type(env).__name__}, not a gymnasium.Env")
        return env


def _register_entry_point(spec: str) -> None:
    module_name, _, attr = spec.partition(":")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except ImportError as err:
        raise ValueError(f"--env {spec!r}: cannot import {module_name!r} ({err})") from None
    except AttributeError:
        raise ValueError(f"--env {spec!r}: module {module_name!r} has no {attr!r}") from None
    if isinstance(obj, type) and issubclass(obj, gym.Env):
        gym.register(gym_id(spec), entry_point=obj, disable_env_checker=True)
    elif callable(obj) and not isinstance(obj, type):
        gym.register(gym_id(spec), entry_point=_CreatorEntryPoint(obj), disable_env_checker=True)
    else:
        raise ValueError(f"--env {spec!r}: allowed: a gymnasium.Env subclass or a function env_config -> Env")


def ensure_registered(spec: str, env_modules: tuple[str, ...] | list[str] = ()) -> tuple[str, ...]:
    """Make ``gym.make(spec)`` work in this process; returns the modules a worker must import first."""
    import envs  # noqa: F401  (Drover's own ids)

    import_env_modules(env_modules)
    modules = tuple(env_modules)
    if ":" in spec and not _registered(spec):
        _register_entry_point(spec)
    if not _registered(spec):
        _import_packages_for(spec)
    if _registered(spec):  # an id an env package registers: a worker process must import that package too
        entry = gym.registry[gym_id(spec)].entry_point
        package = entry.split(":")[0].split(".")[0] if isinstance(entry, str) else None
        if package in ENV_PACKAGES and package not in modules:
            modules += (package,)
    if not _registered(spec):
        close = difflib.get_close_matches(spec, list(gym.registry), n=3, cutoff=0.5)
        hint = f"closest: {', '.join(close)}" if close else "none is close"
        raise ValueError(
            f"--env {spec!r}: not a registered gymnasium id ({hint}); allowed: a registered id, module:Class, "
            "or an id registered by --env-module MODULE"
        )
    return modules


def make_registered(spec: str, env_modules: tuple[str, ...], env_config: dict[str, Any]) -> gym.Env:
    """The Ray registry's creator: register ``spec`` in this (worker) process, then build it."""
    ensure_registered(spec, env_modules)
    return make(spec, **dict(env_config))


def register_user_env(spec: str, env_modules: tuple[str, ...] | list[str] = ()) -> None:
    """``ensure_registered`` here, and a creator under ``spec`` in Ray's registry for the env runners."""
    import envs

    modules = ensure_registered(spec, env_modules)
    if spec in envs.ENTRY_POINTS:
        return  # registered with Ray by ``envs`` itself
    try:
        from ray.tune.registry import register_env
    except ImportError:
        return
    creator = functools.partial(make_registered, spec, modules)
    register_env(spec, lambda env_config: creator(dict(env_config)))
