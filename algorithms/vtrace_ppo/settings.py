"""Every setting VTracePPO adds to IMPALA's, or whose default or range it changes, defined once.

Each :class:`Setting` carries its name (as in the papers: IMPALA, Espeholt et al. 2018; PPO, Schulman
et al. 2017), default, allowed values and meaning. ``VTracePPOConfig`` takes its defaults from here,
its ``training()`` accepts the ``added`` training settings by these names, ``validate()`` checks each
value against ``allowed`` with one error naming the setting and the allowed values, and the settings table of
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
class Allowed:
    """The allowed values of a setting: ``text`` for errors and docs, ``test`` to check a value."""

    text: str
    test: Callable[[Any], bool]


@dataclass(frozen=True)
class Setting:
    """One setting: ``allowed`` is checked by ``validate()`` (a plain string: documented, RLlib checks
    it); ``section`` is the ``AlgorithmConfig`` method that sets it; ``added`` is False for RLlib's own
    settings whose default or range VTracePPO changes."""

    name: str
    default: Any
    allowed: Allowed | str
    doc: str
    section: str = "training"
    added: bool = True

    @property
    def checked(self) -> bool:
        return isinstance(self.allowed, Allowed)

    @property
    def allowed_text(self) -> str:
        return self.allowed.text if isinstance(self.allowed, Allowed) else self.allowed

    def error(self, value: Any) -> str | None:
        """``"NAME = VALUE; allowed values: ALLOWED"`` when ``value`` fails the check, else None."""
        if not isinstance(self.allowed, Allowed) or self.allowed.test(value):
            return None
        return f"{self.name} = {value!r}; allowed values: {self.allowed.text}"


def _real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def number(low: float, high: float) -> Allowed:
    return Allowed(f"a number in [{low}, {high}]", lambda v: _real(v) and low <= v <= high)


def integer(low: int, high: float = math.inf) -> Allowed:
    text = f"an int in [{low}, {high}]" if high != math.inf else f"an int >= {low}"
    return Allowed(text, lambda v: isinstance(v, int) and not isinstance(v, bool) and low <= v <= high)


def optional(allowed: Allowed) -> Allowed:
    return Allowed(f"None or {allowed.text}", lambda v: v is None or allowed.test(v))


def or_schedule(allowed: Allowed) -> Allowed:
    """A value ``allowed`` accepts, or RLlib's piecewise schedule ``[[t0, v0], [t1, v1], ...]`` (RLlib checks it)."""
    return Allowed(
        f"{allowed.text} or a schedule [[t0, v0], [t1, v1], ...]",
        lambda v: isinstance(v, (list, tuple)) or allowed.test(v),
    )


BOOL = Allowed("True, False", lambda v: isinstance(v, bool))
POSITIVE = Allowed("None or a float > 0", lambda v: v is None or (_real(v) and v > 0))
WEIGHTS = Allowed(
    "None or a list of numbers >= 0",
    lambda v: v is None or (isinstance(v, (list, tuple)) and len(v) > 0 and all(_real(x) and x >= 0 for x in v)),
)
TEXT = Allowed("a non-empty string", lambda v: isinstance(v, str) and bool(v))
QUEUE = Allowed("'ray' or redis[s]://HOST:PORT/DB", lambda v: isinstance(v, str))

SETTINGS: tuple[Setting, ...] = (
    # --- V-trace (IMPALA eq. 1 and 4) ---------------------------------------------------------------
    Setting("gamma", 0.99, number(0.0, 1.0), "discount γ", added=False),
    Setting("lambda_", 1.0, number(0.0, 1.0), "V-trace λ: `c_t = λ min(c̄, ρ_t)` (used, unlike APPO)"),
    Setting("vtrace_clip_rho_threshold", 1.0, POSITIVE, "ρ̄, truncation of the value-target IS weights", added=False),
    Setting("vtrace_clip_c_threshold", 1.0, POSITIVE, "c̄, truncation of the trace coefficients"),
    Setting(
        "vtrace_clip_pg_rho_threshold", 1.0, POSITIVE, "ρ̄_pg, truncation of the policy-gradient IS weights", added=False
    ),
    # --- PPO loss -------------------------------------------------------------------------------------
    Setting("clip_param", 0.2, number(1e-6, 10.0), "PPO ε: ratio `π_θ / π_prox` clipped to `[1 − ε, 1 + ε]`"),
    Setting(
        "tau",
        1.0,
        Allowed("a number in (0, 1]", lambda v: _real(v) and 0 < v <= 1),
        "π_prox's step: after every update `π_prox ← τ π_θ + (1 − τ) π_prox` on the weights (an EWMA policy, "
        "Hilton et al. 2021); 1: `π_prox` = the policy at the batch's start (PPO's π_old)",
    ),
    Setting("num_epochs", 2, integer(1, MAX_NUM_EPOCHS), "passes over each train batch", added=False),
    Setting(
        "minibatch_size",
        None,
        "None (whole batch per pass) or a multiple of rollout_fragment_length up to "
        "train_batch_size_per_learner; with shuffle_batch_per_epoch any int in [1, train_batch_size_per_learner]",
        "steps per gradient step",
        added=False,
    ),
    Setting(
        "shuffle_batch_per_epoch",
        False,
        BOOL,
        "True: V-trace targets once per batch, then minibatches of single steps, reshuffled every pass "
        "(PPO's scheme); False: minibatches of whole rows, targets from the current critic per minibatch",
        added=False,
    ),
    Setting("vf_loss_coeff", 0.5, number(0.0, 1e6), "c_V, weight of the value loss", added=False),
    Setting("entropy_coeff", 0.0, or_schedule(number(0.0, 1e3)), "c_H, weight of the entropy bonus", added=False),
    Setting("use_kl_loss", False, BOOL, "add `β KL(μ ‖ π_θ)`; β adapts toward `kl_target`"),
    Setting("kl_coeff", 0.2, number(0.0, 1e6), "initial β"),
    Setting("kl_target", 0.01, number(1e-9, 1e3), "target KL of the adaptive β"),
    Setting(
        "kl_coeff_min",
        0.0,
        number(0.0, 1e6),
        "β's floor: below it β does not fall, so a run of small updates cannot switch the penalty off for good",
    ),
    Setting(
        "kickstart_coeff",
        0.0,
        or_schedule(number(0.0, 1e6)),
        "λ_KS, weight of the kickstarting loss `‖m_θ(s) − a_T(s)‖²` toward the teacher's actions in "
        "`info['teacher_action']` (Schmitt et al. 2018; `algorithms.vtrace_ppo.kickstarting`); 0: off",
    ),
    Setting(
        "kickstart_shortfall_weights",
        None,
        WEIGHTS,
        "κ, one per action dimension: an error where the policy's mean falls short of the teacher's action "
        "weighs κ_i in the kickstarting loss, one above it 1 (`algorithms.vtrace_ppo.kickstarting`); None: all 1",
    ),
    Setting("normalize_advantages", True, BOOL, "standardise `A^pg` per (mini)batch"),
    Setting("normalize_values", True, BOOL, "PopArt value-target normalisation"),
    Setting("value_norm_beta", 0.01, number(1e-9, 1.0), "PopArt statistics' step size β"),
    Setting("lr", 3e-4, or_schedule(number(1e-12, 1.0)), "Adam step size", added=False),
    Setting("grad_clip", 0.5, POSITIVE, "global-norm gradient clipping", added=False),
    # --- data flow ------------------------------------------------------------------------------------
    Setting("max_policy_lag", None, optional(integer(0)), "drop steps sampled more than this many updates ago"),
    Setting("broadcast_interval", 1, integer(1), "learner updates between weight broadcasts", added=False),
    Setting("learner_queue_size", 1, integer(1), "batches in the learner's drop-oldest in-queue", added=False),
    Setting(
        "learner_queue_full",
        "drop_oldest",
        Allowed("'drop_oldest', 'wait'", lambda v: v in ("drop_oldest", "wait")),
        "a full in-queue evicts its oldest batch, or the driver waits until the learner has finished its "
        "batches (every step trained on; with remote learners RLlib's LearnerGroup still drops beyond "
        "max_requests_in_flight_per_learner)",
    ),
    Setting(
        "timeout_s_sampler_manager",
        0.02,
        number(1e-3, 10.0),
        "the driver blocks up to this long when no sample is ready (0 would spin a core)",
        added=False,
    ),
    Setting("train_batch_size_per_learner", 1024, integer(1), "env steps per train batch and learner", added=False),
    Setting("normalize_observations", False, BOOL, "running mean/std observation filter (checkpointed)"),
    # --- Redis transport ------------------------------------------------------------------------------
    Setting("sample_queue", "ray", QUEUE, "how samples travel: Ray object refs, or a Redis list"),
    Setting(
        "redis_password_file",
        None,
        Allowed("None or a file path", lambda v: v is None or (isinstance(v, str) and bool(v))),
        "file whose first line is the Redis password (else $REDIS_PASSWORD, else the URL's own)",
    ),
    Setting(
        "redis_retry_s",
        5.0,
        number(0.0, 3600.0),
        "retries of a Redis call before an outage is declared (then runners send through Ray, training goes on)",
    ),
    Setting("redis_queue_max_len", 64, integer(1), "Redis list bound in messages (one per `sample()` call)"),
    Setting("redis_max_payload_mb", 64.0, number(0.001, 512.0), "larger Redis messages are rejected (counted)"),
    Setting("redis_key_prefix", "drover", TEXT, "Redis key namespace of this experiment"),
    Setting(
        "weights_publish_interval_s", 0.5, number(0.0, 3600.0), "at most one Redis weights publication per interval"
    ),
    # --- other sections (RLlib checks them) -----------------------------------------------------------
    Setting("num_env_runners", 1, "an int >= 0", "remote env runners", "env_runners", added=False),
    Setting(
        "rollout_fragment_length", 64, "an int >= 1", "T, env steps per trajectory chunk", "env_runners", added=False
    ),
    Setting(
        "max_requests_in_flight_per_env_runner",
        1,
        "an int >= 1",
        "sample requests queued per runner (each picks up the newest weights)",
        "env_runners",
        added=False,
    ),
    Setting(
        "num_learners",
        0,
        "an int >= 0",
        "0: the learner runs in the driver; N: N remote learners (DDP)",
        "learners",
        added=False,
    ),
    Setting(
        "num_gpu_loader_threads", 1, "an int >= 1", "host-to-GPU loader threads per learner", "learners", added=False
    ),
    Setting(
        "max_consecutive_env_failures",
        20,
        integer(1, 1_000_000),
        "failed steps of one env in a row (each rebuilds that env) before the run stops with an error",
    ),
    Setting(
        "restart_failed_sub_environments",
        True,
        "True or False",
        "a sub-env that raises in step() is rebuilt alone, that step a truncation (RLlib: False; True recreates all)",
        "fault_tolerance",
        added=False,
    ),
    Setting(
        "delay_between_env_runner_restarts_s",
        2.0,
        "a number >= 0",
        "wait before probing a failed env runner for its restart (RLlib: 60 s)",
        "fault_tolerance",
        added=False,
    ),
    Setting(
        "min_time_s_per_iteration",
        1,
        "a number >= 0",
        "seconds per `train()` iteration at least",
        "reporting",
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
}


def markdown_table(settings: Sequence[Setting] = SETTINGS) -> str:
    """The settings table of ``docs/algorithm.md``."""
    rows = ["| setting | section | default | allowed values | meaning |", "|---|---|---|---|---|"]
    for s in settings:
        origin = "" if s.added else " (RLlib's)"
        rows.append(f"| `{s.name}`{origin} | {s.section} | `{s.default!r}` | {s.allowed_text} | {s.doc} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> None:
    argparse.ArgumentParser(description="Print VTracePPO's settings table (markdown).").parse_args(argv)
    print(markdown_table())


if __name__ == "__main__":
    main()
