"""Sample Factory 2.1.1 on MuJoCo with its own defaults, beside VTracePPO in the learning table (not a test).

Sample Factory needs numpy < 2 and gymnasium 0.29, so it runs from its own venv (``make sample-factory``
builds ``.venv-sf``) and on gymnasium 0.29's v4 MuJoCo envs (Hopper-v4 for Hopper-v5, Ant-v4 for Ant-v5).
Each run is ``sf_examples.mujoco.train_mujoco`` with Sample Factory's MuJoCo defaults and, for a 2-core
machine, 2 workers × 8 envs on the CPU. Its log's "Avg episode reward" (the mean over the last 100
episodes) and total frames make the curve; the rows go into ``bench/results/learning.json`` as system
``SampleFactory`` (``python bench/report.py`` rebuilds the tables).

    make sample-factory
    python bench/sample_factory.py --envs Hopper-v4 Ant-v4 --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTHON = ROOT / ".venv-sf" / "bin" / "python"
RESULTS = ROOT / "bench" / "results" / "learning.json"
SF_ENVS = {"Hopper-v4": "mujoco_hopper", "Ant-v4": "mujoco_ant"}
THRESHOLD = 2000.0  # the goal of the learning table's Hopper/Ant rows
FRAMES = re.compile(r"Total num frames: (\d+)")
REWARD = re.compile(r"Avg episode reward: \[\(0, '(-?[\d.]+|nan)'\)\]")
PROGRESS_EVERY_S = 60.0


def run(env: str, seed: int, steps: int, workers: int, envs_per_worker: int) -> dict:
    """One Sample Factory run; its return curve as (env steps, wall s, mean return of the last 100 episodes)."""
    with tempfile.TemporaryDirectory() as train_dir:
        command = [
            str(PYTHON),
            "-m",
            "sf_examples.mujoco.train_mujoco",
            f"--env={SF_ENVS[env]}",
            f"--experiment={SF_ENVS[env]}_{seed}",
            f"--train_dir={train_dir}",
            f"--seed={seed}",
            f"--train_for_env_steps={steps}",
            f"--num_workers={workers}",
            f"--num_envs_per_worker={envs_per_worker}",
            "--device=cpu",
            "--save_every_sec=600",
            "--with_wandb=False",
        ]
        start = time.perf_counter()
        proc = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
        )
        curve: list[tuple[int, float, float]] = []
        frames, shown = 0, start
        try:
            assert proc.stdout is not None
            for line in proc.stdout:
                if m := FRAMES.search(line):
                    frames = int(m.group(1))
                elif (m := REWARD.search(line)) and m.group(1) != "nan":
                    curve.append((frames, round(time.perf_counter() - start, 2), round(float(m.group(1)), 3)))
                    if time.perf_counter() - shown >= PROGRESS_EVERY_S:
                        shown = time.perf_counter()
                        print(f"  {env} SampleFactory seed {seed}: {frames:,} env steps, return {curve[-1][2]:.1f}")
            code = proc.wait()
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        if code != 0:
            raise SystemExit(f"bench/sample_factory.py: {env} seed {seed} exited with {code}")
    hit = next((c for c in curve if c[2] >= THRESHOLD), None)
    return {
        "system": "SampleFactory",
        "env": env,
        "seed": seed,
        "curve": curve,
        "best_return": max((c[2] for c in curve), default=None),
        "final_return": curve[-1][2] if curve else None,
        "final_return_last_100": curve[-1][2] if curve else None,  # its log's figure is already that mean
        "eval_return": None,
        "eval_episodes": 0,
        "threshold": THRESHOLD,
        "steps_to_threshold": hit[0] if hit else None,
        "wall_s_to_threshold": hit[1] if hit else None,
        "wall_s": round(time.perf_counter() - start, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(SF_ENVS), choices=list(SF_ENVS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="env steps per run")
    parser.add_argument("--workers", type=int, default=2, help="rollout workers (processes)")
    parser.add_argument("--envs-per-worker", type=int, default=8)
    args = parser.parse_args()
    if not PYTHON.exists():
        raise SystemExit("bench/sample_factory.py: no .venv-sf; run `make sample-factory` first")
    data = json.loads(RESULTS.read_text())
    for env in args.envs:
        for seed in args.seeds:
            row = run(env, seed, args.steps, args.workers, args.envs_per_worker)
            print(f"{env} SampleFactory seed {seed}: best {row['best_return']}, final {row['final_return']}")
            same = (env, seed)
            data["results"] = [
                r for r in data["results"] if not (r["system"] == "SampleFactory" and (r["env"], r["seed"]) == same)
            ] + [row]
            RESULTS.write_text(json.dumps(data, indent=1))
    print(f"wrote {RESULTS}; python bench/report.py rebuilds the tables")


if __name__ == "__main__":
    main()
