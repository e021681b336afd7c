"""Training figures exported as Prometheus metrics through ``ray.util.metrics``.

Ray's metrics agent on each node serves them on the node's metrics-export port (``ray start
--metrics-export-port``), with the ``ray_`` prefix Ray adds: ``ray_drover_env_steps_per_s{experiment=...}``.
The Ray dashboard's Metrics view and the Grafana dashboard in ``app/grafana_dashboard.json`` read them.
"""

from __future__ import annotations

import math

from app.metrics import IterationMetrics

# Gauge name → (IterationMetrics field, description). The Grafana dashboard's panels use these names.
GAUGES: dict[str, tuple[str, str]] = {
    "drover_env_steps_per_s": ("env_steps_per_s", "Env steps sampled per second"),
    "drover_env_steps_total": ("env_steps", "Env steps sampled since the start"),
    "drover_episode_return_mean": ("episode_return_mean", "Mean return of the episodes that ended this iteration"),
    "drover_episode_return_mean_last_100": ("episode_return_mean_last_100", "Mean return of the last 100 episodes"),
    "drover_policy_lag_mean": ("policy_lag_mean", "Mean learner updates between sampling and training a step"),
    "drover_policy_lag_max": ("policy_lag_max", "Largest policy lag in the last train batch"),
    "drover_learner_queue_depth": ("learner_queue_depth", "Batches waiting in the learner's sample queue"),
    "drover_dropped_steps": ("dropped_steps", "Env steps dropped (queues full, too stale, learners busy)"),
    "drover_rho_clip_fraction": ("rho_clip_fraction", "Fraction of V-trace importance weights clipped at rho-bar"),
    "drover_learner_updates_per_s": ("learner_updates_per_s", "Learner updates (weight versions) per second"),
    "drover_env_runner_restarts": ("env_runner_restarts", "Env runners restarted after a failure (lifetime)"),
    "drover_env_step_failures": ("env_step_failures", "Env steps that raised (that sub-env rebuilt)"),
    "drover_skipped_updates": ("skipped_updates", "Learner updates skipped for a non-finite loss or gradient"),
    "drover_non_finite_env_steps": ("non_finite_env_steps", "Env steps whose NaN/inf outputs were repaired"),
}

TAG_KEYS = ("experiment", "env")


class DashboardMetrics:
    """One gauge per figure in :data:`GAUGES`, tagged by experiment name and env."""

    def __init__(self, experiment: str, env: str) -> None:
        from ray.util.metrics import Gauge

        self.tags = {"experiment": experiment, "env": env}
        self._gauges = {
            name: (field, Gauge(name, description=text, tag_keys=TAG_KEYS)) for name, (field, text) in GAUGES.items()
        }

    def record(self, m: IterationMetrics) -> None:
        """Set every gauge whose value is known (NaN means "not measured this iteration")."""
        for field, gauge in self._gauges.values():
            value = float(getattr(m, field))
            if math.isfinite(value):
                gauge.set(value, tags=self.tags)
