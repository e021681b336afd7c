"""Return vs env steps and vs wall time: VTracePPO against stock RLlib APPO (not a test).

Both algorithms get the same env runners, envs per runner, rollout length, train batch size and MLP
sizes (the VTracePPO preset's); APPO keeps its own loss settings otherwise. Writes
``bench/results/learning.json`` and ``bench/results/learning.png``.

    python bench/learning.py                              # CartPole-v1, Pendulum-v1, Spider-v0; 1 seed
    python bench/learning.py --envs CartPole-v1 --seeds 0 1 2
    python bench/learning.py --envs Spider-v0 --steps Spider-v0=5000000
    python bench/learning.py --envs Hopper-v5 Ant-v5 --seeds 0 1 2   # any env drover train takes

An env without a preset trains with the defaults of its space kind, as ``drover train --env ID`` does.
Every minute of a run prints a progress line (env steps, steps/s, return). A VTracePPO run ends with
``drover evaluate``'s deterministic rollout (mean actions) of its final policy over ``--eval-episodes``
held-out episodes, beside the final training return (episodes sampled with exploration).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import ray  # noqa: E402

import envs  # noqa: E402,F401  (registers the envs)
from app.evaluate import evaluate  # noqa: E402
from app.experiment import Experiment  # noqa: E402
from app.metrics import RecentReturns, dropped_steps  # noqa: E402
from app.train import save_checkpoint  # noqa: E402

DEFAULT_ENVS = ("CartPole-v1", "Pendulum-v1", "Spider-v0")
# The return each env counts as learned (issue goals for Hopper/Ant: 2,000 at 1M steps); None: no threshold.
THRESHOLDS: dict[str, float | None] = {
    "CartPole-v1": 450.0,
    "Pendulum-v1": -400.0,
    "Spider-v0": None,
    "Hopper-v5": 2000.0,
    "Ant-v5": 2000.0,
}
DEFAULT_STEPS = {"CartPole-v1": 300_000, "Pendulum-v1": 500_000, "Spider-v0": 300_000}
OTHER_ENV_STEPS = 1_000_000  # an env with no entry above
PROGRESS_EVERY_S = 60.0
COLORS = {"VTracePPO": "tab:blue", "APPO": "tab:orange", "SampleFactory": "tab:green"}
RESULTS = Path(__file__).parent / "results"


def appo_config(env: str, seed: int):
    """Stock APPO with the VTracePPO preset's sampling, batch and model sizes."""
    from ray.rllib.algorithms.appo import APPOConfig

    spec = Experiment(env=env, seed=seed).resolved()
    training = {
        k: v for k, v in spec["training"].items() if k in ("lr", "gamma", "train_batch_size_per_learner", "num_epochs")
    }
    config = (
        APPOConfig()
        .environment(env, env_config=spec["env_config"])
        .env_runners(**spec["env_runners"])
        .learners(num_learners=0)
        .training(**training)
        .rl_module(model_config={"fcnet_hiddens": spec["model"]["actor_hiddens"], "vf_share_layers": False})
        .reporting(min_time_s_per_iteration=1)
        .debugging(seed=seed)
    )
    if spec["training"].get("normalize_observations"):
        from ray.rllib.connectors.env_to_module import MeanStdFilter

        config = config.env_runners(env_to_module_connector=lambda env, spaces, device: MeanStdFilter())
    return config


def run(system: str, env: str, seed: int, max_steps: int, eval_episodes: int) -> dict:
    experiment = Experiment(env=env, seed=seed)
    config = experiment.build_config() if system == "VTracePPO" else appo_config(env, seed)
    algo = config.build_algo()
    eval_return = None
    curve, start, steps = [], time.perf_counter(), 0
    recent = RecentReturns()
    shown = start
    try:
        while steps < max_steps:
            result = algo.train()
            steps = int(result["env_runners"].get("num_env_steps_sampled_lifetime", 0) or 0)
            ret = result["env_runners"].get("episode_return_mean", math.nan)
            if not math.isnan(ret):
                curve.append((steps, round(time.perf_counter() - start, 2), round(float(ret), 3)))
                recent.add(float(ret), result["env_runners"].get("num_episodes", 1) or 1)
            now = time.perf_counter()
            if now - shown >= PROGRESS_EVERY_S:
                shown = now
                print(
                    f"  {env} {system} seed {seed}: {steps:,} env steps, {steps / (now - start):,.0f} steps/s, "
                    f"return {ret:.1f}",
                    flush=True,
                )
        wall_s = round(time.perf_counter() - start, 1)
        dropped = dropped_steps(result)
        if system == "VTracePPO" and eval_episodes:
            with tempfile.TemporaryDirectory() as tmp:
                final = Path(save_checkpoint(algo, experiment, Path(tmp) / "final"))
                eval_return = evaluate(final, episodes=eval_episodes, deterministic=True)["episode_return_mean"]
    finally:
        algo.stop()
    threshold = THRESHOLDS.get(env)
    hit = next((c for c in curve if threshold is not None and c[2] >= threshold), None)
    return {
        "system": system,
        "env": env,
        "seed": seed,
        "curve": curve,
        "best_return": max((c[2] for c in curve), default=None),
        "final_return": curve[-1][2] if curve else None,
        "final_return_last_100": None if math.isnan(recent.mean()) else round(recent.mean(), 3),
        "eval_return": None if eval_return is None else round(float(eval_return), 3),
        "eval_episodes": eval_episodes if eval_return is not None else 0,
        "threshold": threshold,
        "steps_to_threshold": hit[0] if hit else None,
        "wall_s_to_threshold": hit[1] if hit else None,
        "wall_s": wall_s,
        # Sampled env steps the learner never trained on (its drop-oldest queue, steps past
        # max_policy_lag): a slower learner on a busier machine learns from fewer of them.
        "dropped_fraction": round(dropped / steps, 3) if steps else None,
    }


def plot(rows: list[dict], path: Path) -> None:
    """One column per task; an env's versions (Sample Factory's v4 MuJoCo envs beside v5) share it."""
    tasks = sorted({r["env"].rsplit("-v", 1)[0] for r in rows})
    fig, axes = plt.subplots(2, len(tasks), figsize=(5 * len(tasks), 7), squeeze=False, constrained_layout=True)
    for j, task in enumerate(tasks):
        group = [r for r in rows if r["env"].rsplit("-v", 1)[0] == task]
        versions = sorted({r["env"] for r in group})
        for r in group:
            if not r["curve"]:
                continue
            steps, wall, ret = zip(*r["curve"], strict=True)
            label = f"{r['system']} seed {r['seed']}" + (f" ({r['env']})" if len(versions) > 1 else "")
            color = COLORS.get(r["system"], "tab:grey")
            axes[0][j].plot(steps, ret, color=color, label=label, alpha=0.8)
            axes[1][j].plot(wall, ret, color=color, label=label, alpha=0.8)
        threshold = next((THRESHOLDS[e] for e in versions if THRESHOLDS.get(e) is not None), None)
        for i, xlabel in enumerate(("env steps", "wall time (s)")):
            ax = axes[i][j]
            if threshold is not None:
                ax.axhline(threshold, color="grey", linestyle="--", linewidth=1)
            ax.set_xlabel(xlabel)
            ax.set_ylabel("episode return (mean)")
            ax.set_title(" / ".join(versions))
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS), help="env ids (as drover train --env)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--systems", nargs="+", default=["VTracePPO", "APPO"], choices=["VTracePPO", "APPO"])
    parser.add_argument("--steps", nargs="*", default=[], metavar="ENV=N", help="step budget per env")
    parser.add_argument("--eval-episodes", type=int, default=10, help="deterministic episodes of the final policy")
    args = parser.parse_args()
    budgets = {**DEFAULT_STEPS, **{k: int(v) for k, v in (s.split("=") for s in args.steps)}}
    for env in args.envs:  # an unknown id: one line before Ray starts
        try:
            Experiment(env=env).resolved()
        except ValueError as err:
            raise SystemExit(f"bench/learning.py: {err}") from None

    ray.init(address="local", num_cpus=4, include_dashboard=False, log_to_driver=False)
    rows = []
    out = RESULTS / "learning.json"
    if out.exists():  # keep earlier runs of other envs/systems/seeds
        rows = [
            r
            for r in json.loads(out.read_text())["results"]
            if not (r["env"] in args.envs and r["system"] in args.systems and r["seed"] in args.seeds)
        ]
    try:
        for env in args.envs:
            for seed in args.seeds:
                for system in args.systems:
                    row = run(system, env, seed, budgets.get(env, OTHER_ENV_STEPS), args.eval_episodes)
                    rows.append(row)
                    print(
                        f"{env:12s} {system:10s} seed {seed}: best {row['best_return']}, steps to threshold "
                        f"{row['steps_to_threshold']}, time to threshold {row['wall_s_to_threshold']} s",
                        flush=True,
                    )
                    out.write_text(json.dumps({"results": rows, "machine": _machine()}, indent=1))
    finally:
        ray.shutdown()
    plot(rows, RESULTS / "learning.png")
    print(f"wrote {out} and {RESULTS / 'learning.png'}")


def _machine() -> dict:
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()}


if __name__ == "__main__":
    main()
