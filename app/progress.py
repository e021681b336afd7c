"""Progress reporting for long runs: a line (or a rich bar on a terminal) per iteration, plus
machine-readable ``progress.csv`` and TensorBoard event files."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from app.metrics import IterationMetrics

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID


def format_eta(seconds: float) -> str:
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    minutes, secs = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"


def progress_line(m: IterationMetrics, eta_s: float) -> str:
    """``iter 12 | 45,056 steps | 3,012 steps/s | return 123.4 (last 100 110.2, best 150.2) | lag 1.5 | ETA 1m20s``."""
    ret = "n/a" if math.isnan(m.episode_return_mean) else f"{m.episode_return_mean:.1f}"
    notes = [
        f"{label} {value:.1f}"
        for label, value in (("last 100", m.episode_return_mean_last_100), ("best", m.best_episode_return_mean))
        if not math.isnan(value)
    ]
    best = f" ({', '.join(notes)})" if notes else ""
    lag = "n/a" if math.isnan(m.policy_lag_mean) else f"{m.policy_lag_mean:.1f}"
    faults = [
        f"{n:,} {what}"
        for n, what in (
            (m.env_runner_restarts, "runner restarts"),
            (m.env_step_failures, "env step failures"),
            (m.skipped_updates, "skipped updates"),
            (m.non_finite_env_steps, "non-finite env steps"),
        )
        if n
    ]
    return (
        f"iter {m.iteration} | {m.env_steps:,} steps | {m.env_steps_per_s:,.0f} steps/s | return {ret}{best} | "
        f"lag {lag} | ETA {format_eta(eta_s)}" + "".join(f" | {f}" for f in faults)
    )


def _header(path: Path) -> list[str]:
    """The header of the CSV file at ``path``; [] when it is missing or empty."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return next(csv.reader(f), [])


def _align_csv(path: Path, fields: list[str]) -> list[str]:
    """The columns to append rows under at ``path``. A run resumed into an output written by an older
    version has another header: its rows are rewritten under this version's columns (then the old-only
    ones, their new cells blank), so no row lands under the wrong column."""
    old = _header(path)
    if not old or old == fields:
        return fields
    merged = fields + [c for c in old if c not in fields]
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=merged, restval="")
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)
    return merged


class ProgressWriter:
    """Writes each iteration to the terminal, ``progress.csv`` and TensorBoard."""

    def __init__(self, output: Path, total: float | None, stream: TextIO = sys.stdout) -> None:
        self.output = output
        self.stream = stream
        self._csv_file: TextIO | None = None
        self._csv: csv.DictWriter[str] | None = None
        self._tb: Any = None  # a tensorboardX SummaryWriter
        self._bar: Progress | None = None
        self._task: TaskID | None = None
        try:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(output / "tensorboard"))
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            self._tb = None
        if stream.isatty():
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), TimeRemainingColumn())
            self._bar.start()
            self._task = self._bar.add_task("starting", total=total)

    def write(self, m: IterationMetrics, eta_s: float, completed: float | None = None) -> None:
        row = m.row()
        if self._csv is None:
            path = self.output / "progress.csv"
            fields = _align_csv(path, list(row))
            new = not _header(path)
            self._csv_file = open(path, "a", newline="")  # noqa: SIM115
            self._csv = csv.DictWriter(self._csv_file, fieldnames=fields, restval="")
            if new:
                self._csv.writeheader()
        self._csv.writerow(row)
        assert self._csv_file is not None  # opened with self._csv
        self._csv_file.flush()
        if self._tb is not None:
            for key, value in row.items():
                if key not in ("iteration", "env_steps") and isinstance(value, (int, float)) and math.isfinite(value):
                    self._tb.add_scalar(f"drover/{key}", value, m.env_steps)
            self._tb.flush()
        line = progress_line(m, eta_s)
        if self._bar is not None:
            assert self._task is not None  # added with self._bar
            self._bar.update(self._task, description=line, completed=completed)
        else:
            print(line, file=self.stream, flush=True)

    def message(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
        if self._csv_file is not None:
            self._csv_file.close()
        if self._tb is not None:
            self._tb.close()
