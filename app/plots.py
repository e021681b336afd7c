"""Learning-curve figures (matplotlib, headless)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_learning_curve(progress_csv: Path, out_png: Path, title: str) -> Path | None:
    """Episode return vs env steps and vs wall time from ``progress.csv``; None when there is no data."""
    if not progress_csv.exists():
        return None
    with open(progress_csv) as f:
        rows = [r for r in csv.DictReader(f) if not math.isnan(float(r["episode_return_mean"]))]
    if not rows:
        return None
    steps = [int(r["env_steps"]) for r in rows]
    wall = [float(r["wall_s"]) for r in rows]
    ret = [float(r["episode_return_mean"]) for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    ax1.plot(steps, ret)
    ax1.set_xlabel("env steps")
    ax2.plot(wall, ret)
    ax2.set_xlabel("wall time (s)")
    for ax in (ax1, ax2):
        ax.set_ylabel("episode return (mean)")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return out_png
