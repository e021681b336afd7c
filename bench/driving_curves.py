"""Driving-v0 learning curves of several ``drover train`` runs on one figure (not a test).

    python bench/driving_curves.py "32 beams, crash 20=runs/driving-lidar" "128 beams=runs/a" "128 beams=runs/b"

Each ``NAME=RUN_DIR`` reads ``RUN_DIR/progress.csv``; runs with the same name are one run continued with
``--resume`` (their rows are joined in env-step order). The training return (stochastic policy, mean
over the episodes of each iteration) is smoothed over 50k env steps (whole windows only: the last
iterations alone would make a spike at the end). Writes
``bench/results/driving_lidar_learning_curve.png``.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

OUT = Path(__file__).resolve().parent / "results" / "driving_lidar_learning_curve.png"
WINDOW = 50_000


def read(run: Path) -> list[tuple[int, float]]:
    with (run / "progress.csv").open() as f:
        rows = [(int(r["env_steps"]), float(r["episode_return_mean"])) for r in csv.DictReader(f)]
    return [(s, r) for s, r in rows if math.isfinite(r)]


def smooth(points: list[tuple[int, float]]) -> tuple[list[int], list[float]]:
    xs, ys = [], []
    for start in range(0, max(points[-1][0] - WINDOW, 0) + 1, WINDOW // 5):  # whole windows only
        window = [r for s, r in points if start <= s < start + WINDOW]
        if window:
            xs.append(start + WINDOW // 2)
            ys.append(sum(window) / len(window))
    return xs, ys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", metavar="NAME=RUN_DIR")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--title", default="Driving-v0, drover train --env Driving-v0, one run per line (2 cores)")
    args = parser.parse_args(argv)
    curves: dict[str, list[tuple[int, float]]] = {}
    for item in args.runs:
        name, _, run = item.partition("=")
        curves.setdefault(name, []).extend(read(Path(run)))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, points in curves.items():
        ax.plot(*smooth(sorted(points)), label=name)
    ax.set_xlabel("env steps")
    ax.set_ylabel("training return (50k-step mean)")
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
