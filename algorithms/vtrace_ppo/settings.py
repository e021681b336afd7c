"""Every setting VTracePPO adds to IMPALA's, or whose default or range it changes, defined once.

Each :class:`Setting` carries its name (as in the papers: IMPALA, Espeholt et al. 2018; PPO, Schulman
et al. 2017), default, allowed values and meaning. ``VTracePPOConfig`` takes its defaults from here,
its ``training()`` accepts the ``added`` training settings by these names, ``validate()`` checks each
value against ``check`` with one error naming the setting and ``allowed``, and the settings table of
``docs/algorithm.md`` is generated from it (``python -m algorithms.vtrace_ppo.settings``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

MAX_NUM_EPOCHS = 32
SECTIONS = ("training", "env_runners", "learners", "reporting")


@dataclass(frozen=True)
class Setting:
    """One setting: ``section`` is the ``AlgorithmConfig`` method that sets it; ``added`` is False for
    RLlib's own settings whose default or range VTracePPO changes."""

    name: str
    default: Any
    allowed: str
    doc: str
    check: Callable[[Any], bool] | None = None
    section: str = "training"
    added: bool = True

    def error(self, value: Any) -> str | None:
        """``"NAME = VALUE; allowed values: ALLOWED"`` when ``value`` fails the check, else None."""
        if self.check is None or self.check(value):
            return None
        return f"{self.name} = {value!r}; allowed values: {self.allowed}"


def _real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def number(low: float, high: float) -> Callable[[Any], bool]:
    return lambda v: _real(v) and low <= v <= high


def integer(low: int, high: float = math.inf) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and low <= v <= high


def optional(check: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda v: v is None or check(v)


def schedule_or(check: Callable[[Any], bool]) -> Callable[[Any], bool]:
    """A number passing ``check``, or RLlib's piecewise schedule ``[[t0, v0], [t1, v1], ...]`` (checked by RLlib)."""
    return lambda v: isinstance(v, (list, tuple)) or check(v)


def boolean(v: Any) -> bool:
    return isinstance(v, bool)


def _nonempty_str(v: Any) -> bool:
    return isinstance(v, str) and bool(v)


def _positive_or_none(v: Any) -> bool:
    return v is None or (_real(v) and v > 0)


BOOL = "True, False"
SETTINGS: tuple[Setting, ...] = (
    # --- V-trace (IMPALA eq. 1 and 4) -----------------------------------------------------------
    Setting("gamma", 0.99, "a number in [0.0, 1.0]", "discount γ", number(0.0, 1.0), added=False),
    Setting(
        "lambda_",
        1.0,
        "a number in [0.0, 1.0]",
        "V-trace λ: `c_t = λ min(c̄, ρ_t)` (used, unlike APPO)",
        number(0.0, 1.0),
    ),
    Setting(
        "vtrace_clip_rho_threshold",
        1.0,
        "None or a float > 0",
        "ρ̄, truncation of the value-target IS weights",
        _positive_or_none,
        added=False,
    ),
    Setting(
        "vtrace_clip_c_threshold",
        1.0,
        "None or a float > 0",
        "c̄, truncation of the trace coefficients",
        _positive_or_none,
    ),
    Setting(
        "vtrace_clip_pg_rho_threshold",
        1.0,
        "None or a float > 0",
        "ρ̄_pg, truncation of the policy-gradient IS weights",
        _positive_or_none,
        added=False,
    ),
    # --- PPO loss ---------------------------------------------------------------------------------
    Setting(
        "clip_param",
        0.2,
        "a number in [1e-06, 10.0]",
        "PPO ε: ratio `π_θ / π_prox` clipped to `[1 − ε, 1 + ε]`",
        number(1e-6, 10.0),
    ),
    Setting(
        "num_epochs",
        2,
        f"an int in [1, {MAX_NUM_EPOCHS}]",
        "passes over each train batch",
        integer(1, MAX_NUM_EPOCHS),
        added=False,
    ),
    Setting(
        "minibatch_size",
        None,
        "None (whole batch per pass) or a multiple of rollout_fragment_length up to train_batch_size_per_learner",
        "rows per gradient step",
        added=False,
    ),
    Setting(
        "vf_loss_coeff",
        0.5,
        "a number in [0.0, 1000000.0]",
        "c_V, weight of the value loss",
        number(0.0, 1e6),
        added=False,
    ),
    Setting(
        "entropy_coeff",
        0.0,
        "a number in [0.0, 1000.0] or a schedule [[t0, v0], [t1, v1], ...]",
        "c_H, weight of the entropy bonus",
        schedule_or(number(0.0, 1e3)),
        added=False,
    ),
    Setting("use_kl_loss", False, BOOL, "add `β KL(μ ‖ π_θ)`; β adapts toward `kl_target`", boolean),
    Setting("kl_coeff", 0.2, "a number in [0.0, 1000000.0]", "initial β", number(0.0, 1e6)),
    Setting("kl_target", 0.01, "a number in [1e-09, 1000.0]", "target KL of the adaptive β", number(1e-9, 1e3)),
    Setting("normalize_advantages", True, BOOL, "standardise `A^pg` per (mini)batch", boolean),
    Setting("normalize_values", True, BOOL, "PopArt value-target normalisation", boolean),
    Setting("value_norm_beta", 0.01, "a number in [1e-09, 1.0]", "PopArt statistics' step size β", number(1e-9, 1.0)),
    Setting(
        "lr",
        3e-4,
        "a number in [1e-12, 1.0] or a schedule [[t0, v0], [t1, v1], ...]",
        "Adam step size",
        schedule_or(number(1e-12, 1.0)),
        added=False,
    ),
    Setting("grad_clip", 0.5, "None or a float > 0", "global-norm gradient clipping", added=False),
    # --- data flow --------------------------------------------------------------------------------
    Setting(
        "max_policy_lag",
        None,
        "None or an int >= 0",
        "drop steps sampled more than this many updates ago",
        optional(integer(0)),
    ),
    Setting(
        "broadcast_interval", 1, "an int >= 1", "learner updates between weight broadcasts", integer(1), added=False
    ),
    Setting(
        "learner_queue_size", 1, "an int >= 1", "batches in the learner's drop-oldest in-queue", integer(1), added=False
    ),
    Setting(
        "timeout_s_sampler_manager",
        0.02,
        "a number in [0.001, 10.0]",
        "the driver blocks up to this long when no sample is ready (0 would spin a core)",
        number(1e-3, 10.0),
        added=False,
    ),
    Setting(
        "train_batch_size_per_learner",
        1024,
        "an int >= 1",
        "env steps per train batch and learner",
        integer(1),
        added=False,
    ),
    Setting("normalize_observations", False, BOOL, "running mean/std observation filter (checkpointed)", boolean),
    # --- Redis transport --------------------------------------------------------------------------
    Setting(
        "sample_queue",
        "ray",
        "'ray' or redis://:PASSWORD@HOST:PORT/DB",
        "how samples travel: Ray object refs, or a Redis list",
        lambda v: isinstance(v, str),
    ),
    Setting(
        "redis_queue_max_len", 64, "an int >= 1", "Redis list bound in messages (one per `sample()` call)", integer(1)
    ),
    Setting(
        "redis_max_payload_mb",
        64.0,
        "a number in [0.001, 512.0]",
        "larger Redis messages are rejected (counted)",
        number(0.001, 512.0),
    ),
    Setting(
        "redis_key_prefix", "drover", "a non-empty string", "Redis key namespace of this experiment", _nonempty_str
    ),
    Setting(
        "weights_publish_interval_s",
        0.5,
        "a number in [0.0, 3600.0]",
        "at most one weights publication to Redis per interval",
        number(0.0, 3600.0),
    ),
    # --- other sections ---------------------------------------------------------------------------
    Setting("num_env_runners", 1, "an int >= 0", "remote env runners", section="env_runners", added=False),
    Setting(
        "rollout_fragment_length",
        64,
        "an int >= 1",
        "T, env steps per trajectory chunk",
        section="env_runners",
        added=False,
    ),
    Setting(
        "max_requests_in_flight_per_env_runner",
        1,
        "an int >= 1",
        "sample requests queued per runner (runners pick up the newest weights before each)",
        section="env_runners",
        added=False,
    ),
    Setting(
        "num_learners",
        0,
        "an int >= 0",
        "0: the learner runs in the driver; N: N remote learners (DDP)",
        section="learners",
        added=False,
    ),
    Setting(
        "num_gpu_loader_threads",
        1,
        "an int >= 1",
        "host-to-GPU loader threads per learner",
        section="learners",
        added=False,
    ),
    Setting(
        "min_time_s_per_iteration",
        1,
        "a number >= 0",
        "seconds per `train()` iteration at least",
        section="reporting",
        added=False,
    ),
)

BY_NAME: dict[str, Setting] = {s.name: s for s in SETTINGS}
# The settings VTracePPOConfig.training() takes on top of IMPALAConfig.training()'s keywords.
ADDED_TRAINING: tuple[str, ...] = tuple(s.name for s in SETTINGS if s.added and s.section == "training")

# Inherited settings VTracePPO does not use: their defaults are the only accepted values.
UNUSED_INHERITED: dict[str, Any] = {
    "_separate_vf_optimizer": False,
    "replay_proportion": 0.0,
    "replay_buffer_num_slots": 0,
    "minibatch_buffer_size": 1,
    "num_multi_gpu_tower_stacks": 1,
    "opt_type": "adam",
    "decay": 0.99,
    "momentum": 0.0,
    "epsilon": 0.1,
    "_lr_vf": 0.0005,
    "learner_queue_timeout": 300,
    # Shuffling rows between passes would break the time-major trajectory layout V-trace needs.
    "shuffle_batch_per_epoch": False,
}


def markdown_table(settings: Sequence[Setting] = SETTINGS) -> str:
    """The settings table of ``docs/algorithm.md``."""
    rows = ["| setting | section | default | allowed values | meaning |", "|---|---|---|---|---|"]
    for s in settings:
        origin = "" if s.added else " (RLlib's)"
        rows.append(f"| `{s.name}`{origin} | {s.section} | `{s.default!r}` | {s.allowed} | {s.doc} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> None:
    argparse.ArgumentParser(description="Print VTracePPO's settings table (markdown).").parse_args(argv)
    print(markdown_table())


if __name__ == "__main__":
    main()
