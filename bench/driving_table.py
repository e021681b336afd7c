"""The Driving-v0 table: the IDM/MOBIL reference driver beside trained policies, on the same held-out
scenarios, scored by ``drover evaluate``'s own code (``app.driving_figures``).

    python bench/driving_table.py --episodes 200 --checkpoint "Drover (lidar)=models/driving-v0"

Every driver gets the same scenario settings (the first checkpoint's, or Driving-v0's defaults) and the
same seeds (``--seed`` … ``--seed + episodes − 1``; 1,000,000 by default: never a training seed), so the
same initial scenarios. A DIR is a checkpoint written by ``drover train`` or a model directory
(``DIR/policy.onnx`` and its sidecar, as ``models/`` ships), acting deterministically either way; each
keeps its own sensor and action settings (:data:`SENSOR_KEYS`: policies trained on different sensors can
share the table) and its own :data:`OWN_KEYS` (what it was trained with that sets no scenario: the
teacher, the reward weights, and the emergency brake and side guard, parts of its car). Writes
``bench/results/driving_table.json`` (the reports, per-episode figures left out) and prints the markdown
table that ``bench/report.py`` puts in ``docs/benchmarks.md``. ``--update`` re-runs only the drivers named
(and IDM/MOBIL) and keeps the others' rows from ``--out``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app import driving_figures  # noqa: E402
from app.evaluate import HELD_OUT_SEED, evaluate  # noqa: E402
from app.experiment import EXPERIMENT_FILE  # noqa: E402
from app.policy.export import shipped_policy, sidecar_path, training_figures  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "driving_table.json"
SENSOR_KEYS = (
    *("lidar", "lidar_beams", "lidar_range"),
    *("camera", "camera_size", "camera_stack", "camera_resolution"),
    *("braking_demand", "crossing_demand"),
    "discrete_controls",
)
OWN_KEYS = ("teacher", "teacher_time_headway", "reward_weights", "emergency_braking", "side_guard")


def _named(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"--checkpoint {text!r}: expected NAME=DIR")
    if not (Path(path) / EXPERIMENT_FILE).is_file() and shipped_policy(Path(path)) is None:
        raise argparse.ArgumentTypeError(f"--checkpoint {text!r}: {path} has no {EXPERIMENT_FILE} nor policy.onnx")
    return name, Path(path)


def _experiment(directory: Path) -> dict:
    """``env_config``, the training figures at the checkpoint (``app.policy.export``'s: its row of
    progress.csv, or the run's result.json; for a ``drover average`` checkpoint, its latest source's) and
    ``averaged`` (the checkpoints a ``drover average`` one averages, else None) of a checkpoint, or of a
    model directory (its sidecar)."""
    policy = shipped_policy(directory)
    if policy is not None:
        spec = json.loads(sidecar_path(policy).read_text())
        averaged = spec.get("averaged_from")
        return {"env_config": spec["env_config"], "training": spec.get("training"), "averaged": averaged}
    experiment = json.loads((directory / EXPERIMENT_FILE).read_text())
    training = training_figures(directory, experiment)
    return {"env_config": experiment["env_config"], "training": training, "averaged": experiment.get("averaged_from")}


def _kept(path: Path, episodes: int, seed: int, env_config: dict, rerun: set[str]) -> dict:
    """The reports, wall times and training figures in ``path`` of the drivers not in ``rerun``; SystemExit
    (one line) when ``path`` was made with other episodes, seeds or env settings."""
    old = json.loads(path.read_text())
    for key, value in (("episodes", episodes), ("first_seed", seed), ("env_config", env_config)):
        if old[key] != value:
            raise SystemExit(f"--update: {path} has {key} = {old[key]!r}, this run {value!r}")
    return {
        part: {name: v for name, v in old.get(part, {}).items() if name not in rerun}
        for part in ("reports", "wall_s", "training")
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=HELD_OUT_SEED)
    parser.add_argument("--checkpoint", type=_named, action="append", default=[], metavar="NAME=DIR")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--update",
        action="store_true",
        help="keep --out's rows of the drivers not named here (same episodes, seeds and env settings)",
    )
    args = parser.parse_args(argv)

    env_config = {}
    if args.checkpoint:
        first = _experiment(args.checkpoint[0][1])["env_config"]
        env_config = {k: v for k, v in first.items() if k not in (*SENSOR_KEYS, *OWN_KEYS)}
    drivers: list[tuple[str, Path | None]] = [("IDM/MOBIL", None), *args.checkpoint]
    reports, seconds, training = {}, {}, {}
    if args.update:
        kept = _kept(args.out, args.episodes, args.seed, env_config, {name for name, _ in drivers})
        reports, seconds, training = kept["reports"], kept["wall_s"], kept["training"]
    for name, checkpoint in drivers:
        start = time.perf_counter()
        if checkpoint is None:
            report = evaluate(None, args.episodes, seed=args.seed, policy="idm", env_overrides=env_config)
        else:
            policy = shipped_policy(checkpoint)
            source = {"checkpoint": None, "policy": policy} if policy is not None else {"checkpoint": checkpoint}
            report = evaluate(
                **source, episodes=args.episodes, deterministic=True, seed=args.seed, env_overrides=env_config
            )
        seconds[name] = time.perf_counter() - start
        reports[name] = {k: v for k, v in report.items() if k != "per_episode"}
        source_run = _experiment(checkpoint) if checkpoint is not None else {}
        if result := source_run.get("training"):
            training[name] = {k: result.get(k) for k in ("env_steps", "wall_s", "episode_return_mean")}
            if averaged := source_run["averaged"]:
                training[name]["averaged_checkpoints"] = len(averaged)
        print(f"{name}: {args.episodes} episodes in {seconds[name]:.0f} s", flush=True)
    reports = {**{name: reports[name] for name, _ in drivers}, **reports}  # the named first, then the kept
    table = driving_figures.markdown_table(reports)
    print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "episodes": args.episodes,
                "first_seed": args.seed,
                "env_config": env_config,
                "reports": reports,
                "table": table,
                "wall_s": seconds,
                "training": training,
                "machine": {"python": platform.python_version()},
            },
            indent=1,
        )
        + "\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
