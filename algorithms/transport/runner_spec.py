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
