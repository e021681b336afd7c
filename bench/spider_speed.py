"""Forward speed of a Spider-v0 run's checkpoints vs env steps (deterministic policy, no video).

    python bench/spider_speed.py runs/spider-fs4 --every 4 --episodes 2

Reads ``RUN/progress.csv`` for the env steps at each checkpoint's iteration, evaluates every
``--every``-th checkpoint with ``drover evaluate``'s code and writes ``bench/results/spider_speed.json``
and ``bench/results/spider_speed.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from app.evaluate import evaluate

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--every", type=int, default=4)
    parser.add_argument("--episodes", type=int, default=2)
    args = parser.parse_args()
    steps_at = {int(r["iteration"]): int(r["env_steps"]) for r in csv.DictReader(open(args.run / "progress.csv"))}
    checkpoints = sorted(args.run.glob("checkpoints/iter_*"))[:: args.every] + [args.run / "checkpoints" / "final"]
    rows = []
    for ckpt in checkpoints:
        report = evaluate(ckpt, episodes=args.episodes, deterministic=True)
        iteration = max(steps_at) if ckpt.name == "final" else int(ckpt.name.split("_")[1])
        rows.append(
            {
                "checkpoint": ckpt.name,
                "env_steps": steps_at[iteration],
                "forward_speed_mean": report["forward_speed_mean"],
                "falls": report["falls"],
                "episode_return_mean": report["episode_return_mean"],
            }
        )
        print(rows[-1], flush=True)
    first_1ms = next((r["env_steps"] for r in rows if r["forward_speed_mean"] >= 1.0 and r["falls"] == 0), None)
    RESULTS.mkdir(exist_ok=True)
    out = {
        "run": args.run.name,
        "episodes_per_checkpoint": args.episodes,
        "first_checkpoint_at_1_m_per_s": first_1ms,
        "checkpoints": rows,
    }
    (RESULTS / "spider_speed.json").write_text(json.dumps(out, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot([r["env_steps"] for r in rows], [r["forward_speed_mean"] for r in rows], marker="o")
    ax.axhline(1.0, color="gray", linestyle="--", label="goal: 1 m/s")
    ax.set_xlabel("env steps")
    ax.set_ylabel("forward speed (m/s, deterministic policy)")
    ax.set_title(f"Spider-v0, VTracePPO ({args.run.name})")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(RESULTS / "spider_speed.png", dpi=120)


if __name__ == "__main__":
    main()
