"""Validation of environment configs: unknown keys fail loudly, naming the key and the allowed ones."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def resolve_config(env_name: str, defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``defaults`` updated with ``overrides``; raise on keys that ``defaults`` does not define."""
    unknown = sorted(set(overrides) - set(defaults))
    if unknown:
        raise ValueError(
            f"{env_name}: unknown env_config key {unknown[0]!r}; allowed keys: {', '.join(sorted(defaults))}"
        )
    return {**defaults, **overrides}


def check_range(env_name: str, key: str, value: float, low: float, high: float) -> None:
    """Raise a one-line error unless ``low <= value <= high``."""
    if not (low <= value <= high):
        raise ValueError(f"{env_name}: env_config {key!r} = {value!r} is out of range [{low}, {high}]")


def check_choice(env_name: str, key: str, value: Any, allowed: tuple[Any, ...]) -> None:
    """Raise a one-line error unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"{env_name}: env_config {key!r} = {value!r}; allowed values: {allowed}")
