"""Environment steps per second on one core with random actions (not a test).

Measures Spider-v0, Driving-v0 (with and without camera) and, for comparison, gymnasium's Ant-v5 and
highway-env's highway-v0 / highway-fast-v0. Writes ``bench/results/env_speed.json``.

    python bench/env_speed.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers Spider-v0 / Driving-v0; selects the headless GL back-end)

CASES = [
    ("Spider-v0", {}),
    ("Driving-v0", {}),
    ("Driving-v0", {"camera": True}),
    ("Ant-v5", {}),
    ("highway-v0", {}),
    ("highway-fast-v0", {}),
]
RESULTS = Path(__file__).parent / "results" / "env_speed.json"


def steps_per_second(name: str, config: dict, seconds: float, seed: int = 0) -> dict:
    if name.startswith("highway"):
        import highway_env  # noqa: F401  (registers highway-v0 and highway-fast-v0)
    env = gym.make(name, **config)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    steps = episodes = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed = time.perf_counter() - start
    env.close()
    return {
        "env": name,
        "config": config,
        "steps": steps,
        "episodes": episodes,
        "seconds": round(elapsed, 2),
        "steps_per_s": round(steps / elapsed, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="measuring time per env (default 10)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    rows = []
    for name, config in CASES:
        row = steps_per_second(name, config, args.seconds)
        rows.append(row)
        print(f"{name:16s} {json.dumps(config):18s} {row['steps_per_s']:9.1f} steps/s")
    machine = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({"results": rows, "machine": machine, "seconds_per_env": args.seconds}, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
