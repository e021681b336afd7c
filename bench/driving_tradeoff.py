"""The Driving-v0 reward as a trade-off: one ``drover tune`` grid over reward weightings (collision penalty
vs progress vs comfort), each trial evaluated on the same held-out scenarios, collision rate against mean
speed with the IDM/MOBIL driver on the same axes.

    python bench/driving_tradeoff.py [--stop-timesteps 250000] [--episodes 100]
    python bench/driving_tradeoff.py --evaluate-only --episodes 200   # the trained grid, evaluated again

Every weighting trains with the same budget, seed and settings (the Driving-v0 preset), through
``drover tune --scheduler fifo`` (every trial to the end) with ``env.reward_weights=grid:[...]``; the
weights not named keep their defaults (``envs.driving.DEFAULT_REWARD_WEIGHTS``). Evaluation: the
deterministic policy of each trial's last checkpoint, seeds ``--seed`` … (held out), scored by
``app.driving_figures``. Writes ``bench/results/driving_tradeoff.json`` and ``driving_tradeoff.png``.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.evaluate import HELD_OUT_SEED, evaluate  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "driving_tradeoff.json"

# name → the reward weights it changes (the rest: DEFAULT_REWARD_WEIGHTS).
WEIGHTINGS: dict[str, dict[str, float]] = {
    "crash 20, no dense cost (first weighting)": {"collision": 20.0, "road_departure": 20.0, "safe_distance": 0.0},
    "crash 200, headway 1 (previous default)": {"headway": 1.0, "safe_distance": 0.0},
    "crash 200, safe distance 1 (default)": {},
    "crash 800, safe distance 2": {"collision": 800.0, "road_departure": 800.0, "safe_distance": 2.0},
    "default, comfort x5": {"jerk": 0.1, "steering_rate": 0.25, "lateral_accel": 0.5},
}
FIGURES = ("collision_rate", "collisions_per_100km", "speed_fraction_mean", "offroad_rate", "jerk_rms_mean")


def run_tune(out: Path, stop_timesteps: int, seed: int) -> None:
    grid = json.dumps(list(WEIGHTINGS.values()))
    command = [
        *(sys.executable, "-m", "app", "tune", "--env", "Driving-v0", "--scheduler", "fifo", "--num-samples", "1"),
        *("--seed", str(seed), "--stop-timesteps", str(stop_timesteps), "--output", str(out)),
        *("--search", f"env.reward_weights=grid:{grid}"),
    ]
    subprocess.run(command, cwd=ROOT, check=True)


def _figures(report: dict[str, Any]) -> dict[str, Any]:
    return {k: report[k] for k in FIGURES}


def plot(rows: list[dict[str, Any]], reference: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, row in enumerate(rows):
        x, y = row["figures"]["speed_fraction_mean"], 100 * row["figures"]["collision_rate"]
        ax.scatter(x, y, s=40)
        offset = (5, 4) if k % 2 == 0 else (5, -12)  # neighbours' labels on either side
        ax.annotate(row["weighting"], (x, y), textcoords="offset points", xytext=offset, fontsize=8)
    x, y = reference["speed_fraction_mean"], 100 * reference["collision_rate"]
    ax.scatter(x, y, marker="*", s=160, color="black")
    ax.annotate("IDM/MOBIL", (x, y), textcoords="offset points", xytext=(6, -10), fontsize=8)
    ax.set_xlabel("mean speed ÷ speed limit")
    ax.set_ylabel("collision rate (% of episodes)")
    ax.set_title("Driving-v0: reward weightings, held-out scenarios")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stop-timesteps", type=int, default=250_000, help="env steps per weighting")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per driver")
    parser.add_argument("--seed", type=int, default=0, help="training seed (evaluation: held-out seeds)")
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "driving-tradeoff")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--evaluate-only", action="store_true", help="evaluate the grid already trained in --runs")
    args = parser.parse_args(argv)

    start = time.perf_counter()
    timing = args.runs / "train_s.json"  # the grid's training wall time, kept for --evaluate-only
    if not args.evaluate_only:
        run_tune(args.runs, args.stop_timesteps, args.seed)
        timing.write_text(json.dumps(round(time.perf_counter() - start, 1)))
    summary = json.loads((args.runs / "best_config.json").read_text())
    train_s = json.loads(timing.read_text()) if timing.is_file() else None
    names = {json.dumps(w, sort_keys=True): name for name, w in WEIGHTINGS.items()}
    rows = []
    for trial in summary["trials"]:
        name = names[json.dumps(trial["params"]["env.reward_weights"], sort_keys=True)]
        if trial["error"] or not trial["checkpoint"]:
            rows.append({"weighting": name, "error": trial["error"] or "no checkpoint"})
            continue
        report = evaluate(Path(trial["checkpoint"]), args.episodes, deterministic=True, seed=HELD_OUT_SEED)
        rows.append(
            {
                "weighting": name,
                "reward_weights": WEIGHTINGS[name],
                "env_steps": trial["env_steps"],
                "training_return": trial["episode_return_mean"],
                "figures": _figures(report),
            }
        )
        print(name, rows[-1]["figures"], flush=True)
    reference = _figures(evaluate(None, args.episodes, seed=HELD_OUT_SEED, policy="idm"))
    rows.sort(key=lambda r: list(WEIGHTINGS).index(r["weighting"]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "rows": rows,
                "idm_mobil": reference,
                "machine": {
                    "platform": platform.platform(),
                    "stop_timesteps": args.stop_timesteps,
                    "episodes": args.episodes,
                    "training_seed": args.seed,
                    "evaluation_seeds_from": HELD_OUT_SEED,
                    "train_s_all_weightings": train_s,
                },
            },
            indent=2,
        )
    )
    plot([r for r in rows if "figures" in r], reference, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
