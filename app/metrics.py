"""The per-iteration figures Drover reports, read out of an RLlib ``Algorithm.train()`` result."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

MODULE = "default_policy"
# Episodes behind ``episode_return_mean_last_100`` (Sample Factory's and the gym benchmarks' "average return").
SMOOTHING_EPISODES = 100
# Env steps dropped since the start, by where: the learner's drop-oldest queue, steps older than
# ``max_policy_lag``, batches RLlib's LearnerGroup did not hand to busy remote learners, the Redis
# list's drop-oldest trim.
DROPPED_STEPS = (
    ("learners", "__all_modules__", "num_env_steps_dropped_queue"),
    ("learners", MODULE, "num_env_steps_dropped_stale"),
    ("learner_group", "num_env_steps_dropped"),
    ("sample_queue", "num_env_steps_dropped"),
)


def finite_or_none(x: Any, digits: int = 4) -> float | None:
    """``x`` as a rounded float for JSON results; None where it is missing, not a number or not finite."""
    try:
        value = float(x)
    except (TypeError, ValueError):
        return None
    return round(value, digits) if math.isfinite(value) else None


def _get(result: dict[str, Any], *path: str, default: float = math.nan) -> float:
    node: Any = result
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return default
        node = node[key]
    try:
        return float(node)
    except (TypeError, ValueError):
        return default


def dropped_steps(result: dict[str, Any]) -> float:
    """Env steps sampled since the start that no learner trained on (``DROPPED_STEPS``' sum)."""
    return sum(_get(result, *path, default=0.0) for path in DROPPED_STEPS)


@dataclass
class IterationMetrics:
    """One row of ``progress.csv``."""

    iteration: int
    wall_s: float
    env_steps: int
    env_steps_per_s: float
    trained_steps: int  # sampled env steps the learners trained on, each counted once
    learner_updates: int
    learner_updates_per_s: float
    episode_return_mean: float
    best_episode_return_mean: float
    episode_len_mean: float
    policy_lag_mean: float
    policy_lag_max: float
    learner_queue_depth: float
    dropped_steps: float
    rho_clip_fraction: float
    ppo_clip_fraction: float
    entropy: float
    vf_loss: float
    policy_loss: float
    mean_kl: float  # KL(μ ‖ π_θ) from the behaviour policy, the last minibatch of the update
    kl_coeff: float  # the adaptive KL penalty's β (0 without use_kl_loss)
    grad_global_norm: float  # the gradient's global norm before clipping, the last minibatch of the update
    explained_variance: float  # 1 − Var(v_s − V) / Var(v_s) of the critic on its targets
    skipped_updates: int = 0  # non-finite loss or gradient: the optimizer step was skipped
    non_finite_env_steps: int = 0  # NaN/inf observations or rewards repaired by the runners
    env_runner_restarts: int = 0  # remote env runners restarted after a failure (lifetime)
    env_step_failures: int = 0  # env steps that raised (that sub-env rebuilt each time; lifetime)
    # The mean return of the last SMOOTHING_EPISODES episodes, across iterations: RLlib's
    # ``episode_return_mean`` is the mean of the episodes that ended in this iteration only.
    episode_return_mean_last_100: float = math.nan
    # Kickstarting (kickstart_coeff > 0): ‖m_θ − a_T‖² to the teacher's actions, and its weight λ_KS.
    kickstart_loss: float = math.nan
    kickstart_coeff: float = math.nan

    def row(self) -> dict[str, Any]:
        return asdict(self)


class RecentReturns:
    """The mean return of the last ``n`` episodes, from per-iteration means and episode counts: the
    newest iterations' means weighted by their counts, the oldest one kept cut to the part within ``n``."""

    def __init__(self, n: int = SMOOTHING_EPISODES) -> None:
        self.n = n
        self._iterations: deque[tuple[float, float]] = deque()  # (mean return, episodes), oldest first

    def add(self, mean_return: float, episodes: float) -> None:
        self._iterations.append((mean_return, float(episodes) if episodes >= 1 else 1.0))
        while sum(c for _, c in self._iterations) - self._iterations[0][1] >= self.n:
            self._iterations.popleft()

    def mean(self) -> float:
        if not self._iterations:
            return math.nan
        newer = sum(c for _, c in list(self._iterations)[1:])
        (oldest, count), *rest = self._iterations
        weights = [min(count, self.n - newer)] + [c for _, c in rest]
        values = [oldest] + [r for r, _ in rest]
        return sum(w * v for w, v in zip(weights, values, strict=True)) / sum(weights)


class MetricsTracker:
    """Carries the last known return across iterations in which no episode finished, and the mean over
    the last ``SMOOTHING_EPISODES`` episodes."""

    def __init__(self, start_steps: int = 0) -> None:
        """``start_steps``: the lifetime env steps already done when this run starts (a resumed run)."""
        self.last_return = math.nan
        self.best_return = -math.inf
        self.last_len = math.nan
        self.recent = RecentReturns()
        self.start_steps = start_steps
        self._last = (0.0, start_steps, 0)

    def update(self, result: dict[str, Any], wall_s: float) -> IterationMetrics:
        steps = int(_get(result, "env_runners", "num_env_steps_sampled_lifetime", default=0.0) or 0)
        ret = _get(result, "env_runners", "episode_return_mean")
        if not math.isnan(ret):
            self.last_return = ret
            self.best_return = max(self.best_return, ret)
            self.last_len = _get(result, "env_runners", "episode_len_mean")
            self.recent.add(ret, _get(result, "env_runners", "num_episodes", default=1.0))
        updates = int(_get(result, "learners", "__all_modules__", "num_learner_updates", default=0.0) or 0)
        last_wall, last_steps, last_updates = self._last
        elapsed = max(wall_s - last_wall, 1e-9)
        self._last = (wall_s, steps, updates)
        learner = ("learners", MODULE)
        return IterationMetrics(
            iteration=int(result.get("training_iteration", 0)),
            wall_s=round(wall_s, 3),
            env_steps=steps,
            env_steps_per_s=round((steps - last_steps) / elapsed, 1),
            trained_steps=int(_get(result, "learners", "__all_modules__", "num_env_steps_trained_distinct", default=0)),
            learner_updates=updates,
            learner_updates_per_s=round((updates - last_updates) / elapsed, 2),
            episode_return_mean=self.last_return,
            best_episode_return_mean=self.best_return if self.best_return > -math.inf else math.nan,
            episode_len_mean=self.last_len,
            policy_lag_mean=_get(result, *learner, "policy_lag_mean"),
            policy_lag_max=_get(result, *learner, "policy_lag_max"),
            learner_queue_depth=_get(result, "learners", "__all_modules__", "learner_queue_depth"),
            dropped_steps=dropped_steps(result),
            rho_clip_fraction=_get(result, *learner, "rho_clip_fraction"),
            ppo_clip_fraction=_get(result, *learner, "ppo_clip_fraction"),
            entropy=_get(result, *learner, "entropy"),
            vf_loss=_get(result, *learner, "vf_loss"),
            policy_loss=_get(result, *learner, "policy_loss"),
            mean_kl=_get(result, *learner, "mean_kl"),
            kl_coeff=_get(result, *learner, "kl_coeff"),
            grad_global_norm=_get(result, *learner, "gradients_default_optimizer_global_norm"),
            explained_variance=_get(result, *learner, "explained_variance"),
            skipped_updates=int(
                _get(result, "learners", "__all_modules__", "num_updates_skipped_non_finite", default=0)
            ),
            non_finite_env_steps=int(_get(result, "env_runners", "num_env_steps_non_finite", default=0)),
            env_runner_restarts=int(_get(result, "fault_tolerance", "num_remote_worker_restarts", default=0)),
            env_step_failures=int(_get(result, "env_runners", "num_env_step_failures", default=0)),
            episode_return_mean_last_100=self.recent.mean(),
            kickstart_loss=_get(result, *learner, "kickstart_loss"),
            kickstart_coeff=_get(result, *learner, "kickstart_coeff"),
        )
