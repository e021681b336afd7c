"""The runner spec: what an env runner outside Ray needs to sample exactly like the runners inside it.

Published with the weights (``drover.weights`` message, ``experiment`` section) so that an external
actor (``app/external_actor.py``) rebuilds the same env, connectors and RLModule.
"""

from __future__ import annotations

from typing import Any

# The training settings that change what a runner computes.
RUNNER_TRAINING_KEYS = ("normalize_observations", "gamma")


def runner_spec(config: Any) -> dict[str, Any]:
    """The env, its config, the model config and the sampling settings of ``config`` (JSON-able)."""
    return {
        "env": config.env,
        "env_config": dict(config.env_config),
        "model_config": dict(config.model_config or {}),
        "num_envs_per_env_runner": config.num_envs_per_env_runner,
        "rollout_fragment_length": config.get_rollout_fragment_length(),
        "training": {k: getattr(config, k) for k in RUNNER_TRAINING_KEYS},
        "seed": config.seed,
    }


MAX_ENVS = 1024
MAX_FRAGMENT = 100_000


def _json_like(x: Any, depth: int = 0) -> bool:
    if depth > 8:
        return False
    if x is None or isinstance(x, (bool, int, float, str)):
        return not isinstance(x, str) or len(x) <= 1000
    if isinstance(x, (list, tuple)):
        return len(x) <= 1000 and all(_json_like(v, depth + 1) for v in x)
    if isinstance(x, dict):
        return len(x) <= 1000 and all(isinstance(k, str) and _json_like(v, depth + 1) for k, v in x.items())
    return False


def check_runner_spec(spec: Any) -> None:
    """ValueError (one line naming the field) unless ``spec`` has the shape ``runner_spec`` writes."""

    def positive_int(x: Any, high: int) -> bool:
        return type(x) is int and 1 <= x <= high

    keys = {"env", "env_config", "model_config", "num_envs_per_env_runner", "rollout_fragment_length", "training"}
    if not isinstance(spec, dict) or not keys <= set(spec) or not set(spec) <= keys | {"seed"}:
        raise ValueError(f"experiment: expected the keys {sorted(keys | {'seed'})}")
    training = spec["training"]
    checks = {
        "env": isinstance(spec["env"], str) and 0 < len(spec["env"]) <= 200,
        "env_config": isinstance(spec["env_config"], dict) and _json_like(spec["env_config"]),
        "model_config": isinstance(spec["model_config"], dict) and _json_like(spec["model_config"]),
        "num_envs_per_env_runner": positive_int(spec["num_envs_per_env_runner"], MAX_ENVS),
        "rollout_fragment_length": positive_int(spec["rollout_fragment_length"], MAX_FRAGMENT),
        "training": isinstance(training, dict) and set(training) == set(RUNNER_TRAINING_KEYS),
        "seed": spec.get("seed") is None or type(spec.get("seed")) is int,
    }
    if checks["training"]:
        checks["training"] = type(training["normalize_observations"]) is bool and (
            isinstance(training["gamma"], (int, float)) and 0.0 <= training["gamma"] <= 1.0
        )
    bad = [k for k, ok in checks.items() if not ok]
    if bad:
        raise ValueError(f"experiment: bad {bad[0]!r} ({str(spec.get(bad[0]))[:80]!r})")
