"""``drover train``: run VTracePPO until a stop condition, with progress, results and checkpoints.

Writes into ``--output``: ``progress.csv`` (one row per iteration), ``result.json`` (atomically),
``checkpoints/`` (every ``--checkpoint-every`` iterations, the newest ``--keep-checkpoints`` of them and
the best-return one kept, and ``final`` at the end), ``tensorboard/`` event files and
``learning_curve.png``. SIGINT/SIGTERM (``ray job stop``) finish the current iteration (≥ 1 s), save a
final checkpoint and exit cleanly; ``app/job_runtime_env.json`` gives ``ray job stop`` 30 s before its
SIGKILL (``RAY_JOB_STOP_WAIT_TIME_S``, 3 s by default). A second signal stops at once, with one line.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.checkpoints import CheckpointKeeper, record_written, warn_if_untrusted, write_json_atomic
from app.dashboard_metrics import DashboardMetrics
from app.experiment import EXPERIMENT_FILE, Experiment, UsageError
from app.metrics import IterationMetrics, MetricsTracker, finite_or_none
from app.plots import plot_learning_curve
from app.progress import ProgressWriter


@dataclass
class StopConditions:
    """Stop at whichever comes first; at least one must be set."""

    timesteps: int | None = None
    episode_return: float | None = None
    time_s: float | None = None

    def reached(self, m: IterationMetrics) -> str | None:
        if self.timesteps is not None and m.env_steps >= self.timesteps:
            return "stop-timesteps"
        if self.episode_return is not None and not math.isnan(m.episode_return_mean):
            if m.episode_return_mean >= self.episode_return:
                return "stop-return"
        if self.time_s is not None and m.wall_s >= self.time_s:
            return "stop-time-s"
        return None

    def eta_s(self, m: IterationMetrics, start_steps: int = 0) -> float:
        """Seconds to the nearest of the step and time budgets at this run's rate: ``m.wall_s`` counts from
        this run's start, and a resumed run began at ``start_steps`` (the checkpoint's env steps)."""
        etas = []
        if self.timesteps is not None and m.env_steps > start_steps:
            etas.append((self.timesteps - m.env_steps) * m.wall_s / (m.env_steps - start_steps))
        if self.time_s is not None:
            etas.append(self.time_s - m.wall_s)
        return min(etas) if etas else math.nan

    def fraction(self, m: IterationMetrics) -> float | None:
        parts = []
        if self.timesteps:
            parts.append(m.env_steps / self.timesteps)
        if self.time_s:
            parts.append(m.wall_s / self.time_s)
        return min(max(parts), 1.0) if parts else None


class _StopSignal:
    """Turns SIGINT/SIGTERM into a flag checked between iterations."""

    def __init__(self) -> None:
        self.received: str | None = None
        self._previous: dict[signal.Signals, Any] = {}

    def __enter__(self) -> _StopSignal:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.received is not None:  # a second signal: stop now, one line and no traceback
            name = signal.Signals(signum).name
            # printed here: code that the exit unwinds through (Ray's, RLlib's) must not be able to lose it
            print(f"drover: second signal ({name}): stopped without a final checkpoint", file=sys.stderr, flush=True)
            raise SystemExit(1)
        self.received = signal.Signals(signum).name

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def init_ray(num_cpus: int | None = None, env_vars: dict[str, str] | None = None) -> bool:
    """Join ``RAY_ADDRESS`` when set (as inside ``ray job submit``), else start an embedded local Ray on
    127.0.0.1 (``app.local_ray``);
    ``env_vars`` go to every worker through the job's runtime environment. False if Ray was already up."""
    import ray

    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": env_vars} if env_vars else None
    if os.environ.get("RAY_ADDRESS"):
        ray.init(address=os.environ["RAY_ADDRESS"], runtime_env=runtime_env)
    else:
        from app.local_ray import start_local_ray

        start_local_ray(num_cpus or max(os.cpu_count() or 1, 2) + 1, runtime_env=runtime_env)
    return True


def train(
    experiment: Experiment,
    stop: StopConditions,
    output: Path,
    checkpoint_every: int = 10,
    resume: Path | None = None,
    name: str | None = None,
    keep_checkpoints: int = 3,
) -> dict[str, Any]:
    """Run one experiment; returns what it writes to ``result.json``. ``name`` tags the dashboard
    metrics (default: the output directory's name)."""
    if stop.timesteps is None and stop.episode_return is None and stop.time_s is None:
        raise UsageError("no stop condition: set --stop-timesteps, --stop-return or --stop-time-s")
    if (
        resume is not None
        and not (resume / "algorithm_state.pkl").exists()
        and not (resume / "rllib_checkpoint.json").exists()
    ):
        raise UsageError(f"--resume {str(resume)!r}: not an RLlib checkpoint directory")
    config = experiment.build_config()  # validated before any cluster resource starts
    if resume is not None:
        check_resume(resume, experiment)
        warn_if_untrusted(resume)
    check_output(output)
    keeper = CheckpointKeeper(keep_checkpoints, protected=resume)

    started_ray = init_ray(
        num_cpus=experiment.num_env_runners + experiment.num_learners + 2, env_vars=experiment.worker_env_vars()
    )
    algo = config.build_algo()
    if resume is not None:
        algo.restore_from_path(str(resume.resolve()))

    start_steps = restored_env_steps(algo) if resume is not None else 0
    tracker = MetricsTracker(start_steps=start_steps)
    dashboard = DashboardMetrics(name or output.resolve().name, experiment.env)
    writer = ProgressWriter(output, total=1.0)
    ckpt_dir = output / "checkpoints"
    checkpoint = None
    reason = None
    start = time.perf_counter()
    last: IterationMetrics | None = None
    error: str | None = None
    with _StopSignal() as stop_signal:  # also around the final save and the shutdown: a 2nd signal ends them
        try:
            try:
                while reason is None:
                    result = algo.train()
                    last = tracker.update(result, time.perf_counter() - start)
                    writer.write(last, stop.eta_s(last, start_steps), completed=stop.fraction(last))
                    dashboard.record(last)
                    reason = stop.reached(last) or stop_signal.received
                    if checkpoint_every and last.iteration % checkpoint_every == 0 and reason is None:
                        checkpoint = save_checkpoint(algo, experiment, ckpt_dir / f"iter_{last.iteration:06d}")
                        keeper.add(Path(checkpoint), last.episode_return_mean)
            except Exception as err:  # a persistently failing env, a dead learner, a full disk: end cleanly
                reason, error = "error", _one_line(err)
            try:
                checkpoint = save_checkpoint(algo, experiment, ckpt_dir / "final")
                writer.message(f"stopped ({reason}); checkpoint {checkpoint}")
            except Exception as err:
                error = error or f"final checkpoint not written: {_one_line(err)}"
        finally:
            writer.close()
            algo.stop()
            if started_ray:  # here rather than in Ray's atexit hook, where a signal would print a traceback
                import ray

                ray.shutdown()

    wall = time.perf_counter() - start
    summary = {
        "env": experiment.env,
        "stop_reason": reason,
        "iterations": last.iteration if last else 0,
        "env_steps": last.env_steps if last else 0,
        "episode_return_mean": finite_or_none(last.episode_return_mean) if last else None,
        "best_episode_return_mean": finite_or_none(last.best_episode_return_mean) if last else None,
        "wall_s": round(wall, 2),
        "skipped_updates": last.skipped_updates if last else 0,
        "non_finite_env_steps": last.non_finite_env_steps if last else 0,
        "env_runner_restarts": last.env_runner_restarts if last else 0,
        "env_step_failures": last.env_step_failures if last else 0,
        # this run's steps over this run's time (a resumed run's lifetime count includes earlier runs)
        "env_steps_per_s": round(((last.env_steps if last else 0) - tracker.start_steps) / max(wall, 1e-9), 1),
        "best_checkpoint": str(keeper.best()) if keeper.best() is not None else None,
        "checkpoint": checkpoint,
        "error": error,
        "config": experiment.resolved(),
    }
    write_json_atomic(output / "result.json", summary)
    plot_learning_curve(output / "progress.csv", output / "learning_curve.png", title=f"VTracePPO on {experiment.env}")
    if error is not None:
        raise TrainingFailed(f"training stopped: {error}; last checkpoint {checkpoint}; results {output}")
    return summary


class TrainingFailed(RuntimeError):
    """The run ended on an error (after its final checkpoint and result.json): one line, exit code 1."""


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}"[:500]


def check_output(output: Path) -> None:
    """UsageError (one line) unless ``output`` is, or can be made, a writable directory: before Ray starts."""
    if output.exists() and not output.is_dir():
        raise UsageError(f"--output {str(output)!r} is a file; allowed: a directory (created if missing)")
    try:
        output.mkdir(parents=True, exist_ok=True)
        probe = output / ".drover-write-probe"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        why = f"--output {str(output)!r} is not writable ({err.strerror})"
        raise UsageError(f"{why}; allowed: a writable directory") from None


RESUME_KEYS = ("env", "preset", "env_config", "model", "training", "num_learners")


def check_resume(resume: Path, experiment: Experiment) -> None:
    """UsageError (one line) when the run would resume a checkpoint of another env or other settings
    (what its ``drover_experiment.json`` records), before Ray starts."""
    path = resume / EXPERIMENT_FILE
    if not path.is_file():
        raise UsageError(f"--resume {str(resume)!r}: no {EXPERIMENT_FILE} (not written by drover train)")
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"--resume {str(resume)!r}: unreadable {EXPERIMENT_FILE} ({err})") from None
    now = json.loads(json.dumps(experiment.resolved(), default=str))
    for key in RESUME_KEYS:
        a, b = saved.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
            if diff:
                k = diff[0]
                raise UsageError(
                    f"--resume {str(resume)!r}: {key}.{k} = {b.get(k)!r} here, {a.get(k)!r} in the checkpoint; "
                    "allowed: the checkpoint's settings"
                )
        elif a != b:
            raise UsageError(
                f"--resume {str(resume)!r}: {key} = {b!r} here, {a!r} in the checkpoint; allowed: the checkpoint's"
            )


def restored_env_steps(algo) -> int:
    """The lifetime env steps of a restored algorithm (its metrics logger is part of the checkpoint)."""
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

    return int(algo.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME), default=0) or 0)


def save_checkpoint(algo, experiment: Experiment, path: Path) -> str:
    """RLlib's checkpoint plus ``drover_experiment.json`` (env, preset, overrides: what ``drover
    evaluate`` needs to rebuild the env and connectors without unpickling a config)."""
    checkpoint = Path(algo.save_to_path(str(path.resolve())))
    (checkpoint / EXPERIMENT_FILE).write_text(json.dumps(experiment.resolved(), indent=2, default=str))
    record_written(checkpoint)
    return str(checkpoint)
