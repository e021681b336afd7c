"""``drover`` command line: argument parsing and one-line errors (exit 2) before Ray starts."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import NoReturn

from app.evaluate import HELD_OUT_SEED, REFERENCE_POLICIES, VIDEO_SUFFIXES
from app.experiment import Experiment, UsageError, load_config_file, parse_overrides
from app.placement import PLACEMENTS
from app.presets import PRESETS
from app.train import TrainingFailed
from app.tune_search import DISTRIBUTIONS, SCHEDULERS

MAX_RUNNERS = 1024  # env runners of one experiment
MAX_ENVS = 4096  # envs per runner
EXPORT_FORMATS = ("onnx", "torchscript")  # app.policy.export.FORMATS, without importing torch here

TRAIN_EXAMPLES = """examples:
  drover train --env Spider-v0 --stop-time-s 540
  drover train --env CartPole-v1 --stop-return 450 --output runs/cartpole
  drover train --env Driving-v0 --preset discrete-controls --num-env-runners 4 --set lr=1e-4 env.friction=0.8
  drover train --env Spider-v0 --resume runs/spider/checkpoints/final --stop-timesteps 2000000
"""

TUNE_EXAMPLES = """examples:
  drover tune --env CartPole-v1 --num-samples 8 --search lr=loguniform:1e-4:1e-3 entropy_coeff=choice:0,0.01
  drover tune --env Spider-v0 --scheduler pbt --num-samples 4 --max-concurrent 2 --search lr=loguniform:3e-5:3e-4
  drover tune --env CartPole-v1 --output runs/tune --resume   # continue an interrupted search
  drover tune --env Driving-v0 --scheduler fifo --num-samples 1 \\
      --search 'env.reward_weights=grid:[{"collision": 50}, {"collision": 800}]'   # every weighting once
"""

EVALUATE_EXAMPLES = """examples:
  drover evaluate --checkpoint runs/spider/checkpoints/final --episodes 10 --deterministic
  drover evaluate --checkpoint runs/driving/checkpoints/final --video runs/driving/drive.mp4
  drover evaluate --policy runs/spider/policy.onnx --episodes 10
  drover evaluate --policy idm --env Driving-v0 --episodes 200 --output runs/idm/evaluation.json   # IDM/MOBIL
  drover evaluate --policy idm --set env.lanes_count=2 env.stalled_vehicles=0 --episodes 50
"""

EXPORT_EXAMPLES = """examples:
  drover export --checkpoint runs/spider/checkpoints/final --out runs/spider/policy.onnx
  drover export --checkpoint runs/spider/checkpoints/final --format torchscript --out runs/spider/policy.pt
  drover export --checkpoint runs/spider/checkpoints/final --stochastic --out runs/spider/policy-sampling.onnx
  drover export --checkpoint runs/driving/checkpoints/final --set env.emergency_braking=0.7 --out runs/driving/p.onnx
"""

AVERAGE_EXAMPLES = """examples:
  drover average --checkpoint runs/driving/checkpoints/iter_000800 runs/driving/checkpoints/iter_000900 \\
      runs/driving/checkpoints/final --out runs/driving/checkpoints/mean_800_final
  drover evaluate --checkpoint runs/driving/checkpoints/mean_800_final --episodes 200 --seed 3000000
"""

SERVE_EXAMPLES = """examples:
  drover serve --checkpoint runs/spider/policy.onnx --port 8000
  curl -s -X POST http://127.0.0.1:8000/act -d '{"observation": [0.1, 0.2, ...]}'
  drover serve --checkpoint runs/spider/checkpoints/final      # exports to ONNX first
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        self.exit(2, f"drover: error: {message}\n")


def _number(name: str, kind: type, minimum: float, inclusive: bool = True, maximum: float | None = None):
    """An argparse type: a finite ``kind`` (int or float) at least (or above) ``minimum`` and at most
    ``maximum``, else a one-line error."""
    bound = f">= {minimum}" if inclusive else f"> {minimum}"
    if maximum is not None:
        bound += f" and <= {maximum}"
    expected = f"expected {'an integer' if kind is int else 'a number'} {bound}"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: {expected}") from None
        if not math.isfinite(value) or value < minimum or (value == minimum and not inclusive):
            raise argparse.ArgumentTypeError(f"{name} {text!r}: {expected}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: {expected}")
        return value

    return parse


def _add_experiment_args(p: argparse.ArgumentParser) -> None:
    """The flags that pick an experiment (shared by train and tune)."""
    p.add_argument(
        "--env",
        required=True,
        help=f"a gymnasium id (presets for {', '.join(PRESETS)}; others start from their space kind's defaults), "
        "or module:Class / module:make_env",
    )
    p.add_argument(
        "--env-module",
        action="append",
        default=[],
        metavar="MODULE",
        help="import MODULE first (it registers env ids), here and in every env runner; repeatable",
    )
    p.add_argument("--preset", default="default", help="preset name (see app/presets.py)")
    p.add_argument("--config", metavar="FILE.yaml", help="settings layer between the preset and --set (preset keys)")
    p.add_argument("--num-env-runners", type=_number("--num-env-runners", int, 1, maximum=MAX_RUNNERS), default=1)
    p.add_argument("--num-envs-per-runner", type=_number("--num-envs-per-runner", int, 1, maximum=MAX_ENVS))
    p.add_argument(
        "--num-learners",
        type=_number("--num-learners", int, 0, maximum=256),
        default=0,
        help="0: one learner in the driver process; N: N remote learners (DDP)",
    )
    p.add_argument(
        "--placement",
        choices=PLACEMENTS,
        default="any",
        help="any: wherever CPUs are free; resources: runners/learners need drover_env_runner/"
        "drover_learner node resources (see cluster.yaml)",
    )
    p.add_argument(
        "--sample-queue",
        default="ray",
        metavar="ray|redis[s]://HOST:PORT/DB",
        help="where samples travel: Ray's object store (default) or a Redis list (password: $REDIS_PASSWORD, "
        "--redis-password-file, or in the URL)",
    )
    p.add_argument("--redis-password-file", metavar="FILE", help="file whose first line is the Redis password")
    p.add_argument("--seed", type=int)
    p.add_argument(
        "--set",
        nargs="*",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="overrides: training settings (lr=1e-4), env.KEY, model.KEY, env_runners.KEY, learners.KEY",
    )


def _experiment(args: argparse.Namespace) -> Experiment:
    return Experiment(
        env=args.env,
        preset=args.preset,
        seed=args.seed,
        num_env_runners=args.num_env_runners,
        num_envs_per_runner=args.num_envs_per_runner,
        num_learners=args.num_learners,
        placement=args.placement,
        sample_queue=args.sample_queue,
        redis_password_file=args.redis_password_file,
        overrides=parse_overrides(args.set),
        env_modules=tuple(args.env_module),
        config_layer=load_config_file(args.config) if args.config else {},
        config_file=args.config,
    )


def _video_path(text: str) -> Path:
    path = Path(text)
    if path.suffix not in VIDEO_SUFFIXES:
        raise argparse.ArgumentTypeError(f"--video {text!r}: allowed suffixes: {', '.join(VIDEO_SUFFIXES)}")
    return path


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="drover", description="Drover: asynchronous V-trace PPO training on Ray RLlib.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    raw = argparse.RawDescriptionHelpFormatter

    t = sub.add_parser("train", help="train an agent", epilog=TRAIN_EXAMPLES, formatter_class=raw)
    _add_experiment_args(t)
    t.add_argument("--stop-timesteps", type=_number("--stop-timesteps", int, 1), help="env steps budget")
    t.add_argument(
        "--stop-return",
        type=_number("--stop-return", float, -math.inf),
        help="stop once the mean episode return reaches this",
    )
    t.add_argument(
        "--stop-time-s", type=_number("--stop-time-s", float, 0.0, inclusive=False), help="wall-clock budget in seconds"
    )
    t.add_argument("--output", type=Path, default=Path("runs/latest"), help="results directory")
    t.add_argument("--name", help="experiment name tagging the dashboard metrics (default: the output dir's name)")
    t.add_argument(
        "--checkpoint-every",
        type=_number("--checkpoint-every", int, 0),
        default=10,
        help="iterations between checkpoints (0: only the final one)",
    )
    t.add_argument(
        "--keep-checkpoints",
        type=_number("--keep-checkpoints", int, 1, maximum=10_000),
        default=3,
        help="periodic checkpoints kept: the newest N, plus the best-return one and final",
    )
    t.add_argument("--resume", type=Path, help="checkpoint directory to continue from")
    t.add_argument("--print-config", action="store_true", help="print the resolved settings (JSON) and exit")

    s = sub.add_parser("tune", help="search hyper-parameters with Ray Tune", epilog=TUNE_EXAMPLES, formatter_class=raw)
    _add_experiment_args(s)
    s.add_argument("--num-samples", type=_number("--num-samples", int, 1), default=4, help="trials to run")
    s.add_argument("--scheduler", choices=SCHEDULERS, default="asha", help="trial scheduler")
    s.add_argument(
        "--search",
        nargs="*",
        default=[],
        metavar="KEY=DIST:ARGS",
        help=f"search terms; DIST one of {', '.join(DISTRIBUTIONS)}",
    )
    s.add_argument(
        "--max-concurrent", type=_number("--max-concurrent", int, 1), default=1, help="trials running at once"
    )
    s.add_argument("--stop-timesteps", type=_number("--stop-timesteps", int, 1), help="env steps per trial")
    s.add_argument(
        "--perturbation-interval",
        type=_number("--perturbation-interval", int, 1),
        help="pbt: env steps between exploit/explore rounds (default: an eighth of --stop-timesteps)",
    )
    s.add_argument("--output", type=Path, default=Path("runs/tune"), help="results directory")
    s.add_argument("--resume", action="store_true", help="continue the interrupted search stored in --output")

    e = sub.add_parser("evaluate", help="evaluate a checkpoint", epilog=EVALUATE_EXAMPLES, formatter_class=raw)
    source = e.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--checkpoint",
        type=Path,
        help="checkpoint directory written by drover train, or a model directory (DIR/policy.onnx + sidecar)",
    )
    source.add_argument(
        "--policy",
        type=_policy,
        help=f"exported policy FILE.onnx (drover export), or a reference driver: {', '.join(REFERENCE_POLICIES)}",
    )
    e.add_argument(
        "--env", help="the env to evaluate on: the one the policy was trained on, or the driver drives (a check)"
    )
    e.add_argument("--episodes", type=_number("--episodes", int, 1), default=5)
    e.add_argument("--video", type=_video_path, help="record the first episode to FILE.mp4 or FILE.gif")
    e.add_argument("--deterministic", action="store_true", help="take the mean / most likely action")
    e.add_argument(
        "--seed",
        type=_number("--seed", int, 0),
        default=HELD_OUT_SEED,
        help=f"seed of the first episode, then +1 per episode (default {HELD_OUT_SEED:,}: not a training seed)",
    )
    e.add_argument(
        "--set", nargs="+", action="extend", default=[], metavar="env.KEY=VALUE", help="env settings for the evaluation"
    )
    e.add_argument("--output", type=Path, help="JSON report (default: CHECKPOINT/../evaluation.json)")

    x = sub.add_parser(
        "export", help="export a policy to ONNX or TorchScript", epilog=EXPORT_EXAMPLES, formatter_class=raw
    )
    x.add_argument("--checkpoint", type=Path, required=True, help="checkpoint directory written by drover train")
    x.add_argument("--format", choices=EXPORT_FORMATS, default="onnx")
    x.add_argument("--out", type=Path, required=True, help="the file to write (its sidecar: FILE.json)")
    x.add_argument(
        "--stochastic",
        action="store_true",
        help="sample actions from a noise input (for an external actor); default: deterministic",
    )
    x.add_argument(
        "--set",
        nargs="+",
        action="extend",
        default=[],
        metavar="env.KEY=VALUE",
        help="env settings shipped with the policy, on top of its training's (not its spaces)",
    )

    a = sub.add_parser(
        "average",
        help="average the policy weights of checkpoints of one run",
        epilog=AVERAGE_EXAMPLES,
        formatter_class=raw,
    )
    a.add_argument(
        "--checkpoint",
        type=Path,
        nargs="+",
        required=True,
        help="two or more checkpoint directories of one run; the first gives the filter and optimizer state",
    )
    a.add_argument("--out", type=Path, required=True, help="the checkpoint directory to write (must not exist)")

    v = sub.add_parser("serve", help="serve a policy over HTTP (Ray Serve)", epilog=SERVE_EXAMPLES, formatter_class=raw)
    v.add_argument("--checkpoint", type=Path, required=True, help="checkpoint directory or exported FILE.onnx")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    v.add_argument("--port", type=_number("--port", int, 1, maximum=65535), default=8000)
    v.add_argument(
        "--max-batch-size",
        type=_number("--max-batch-size", int, 1, maximum=4096),
        default=64,
        help="observations per batched onnxruntime call",
    )
    v.add_argument(
        "--batch-wait-ms",
        type=_number("--batch-wait-ms", float, 0.0, maximum=1000.0),
        default=2.0,
        help="how long a batch waits for more requests",
    )
    return parser


def _env_overrides(items: list[str], command: str = "evaluate") -> dict:
    """``--set env.KEY=VALUE ...`` of ``drover evaluate`` or ``export``: the env's settings only."""
    overrides = parse_overrides(items)
    other = sorted(set(overrides) - {"env"})
    if other:
        raise UsageError(f"--set: section {other[0]!r} does not apply to {command}; allowed: env.KEY=VALUE")
    return overrides.get("env", {})


def _policy(text: str) -> Path | str:
    if text in REFERENCE_POLICIES:
        return text
    if Path(text).suffix != ".onnx":
        allowed = ", ".join(REFERENCE_POLICIES)
        raise argparse.ArgumentTypeError(f"--policy {text!r}: expected a FILE.onnx (drover export) or {allowed}")
    return _onnx_path(text)


def _onnx_path(text: str) -> Path:
    path = Path(text)
    if path.suffix != ".onnx":
        raise argparse.ArgumentTypeError(f"--policy {text!r}: expected a FILE.onnx written by drover export")
    if not path.is_file() or not path.with_name(path.name + ".json").is_file():
        raise argparse.ArgumentTypeError(f"--policy {text!r}: no such file, or no sidecar {path.name}.json beside it")
    return path


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "train":
            from app.train import StopConditions, train

            experiment = _experiment(args)
            if args.print_config:
                experiment.build_config()  # validated as a run would be
                print(json.dumps(experiment.resolved(), indent=2, default=str))
                return 0
            stop = StopConditions(args.stop_timesteps, args.stop_return, args.stop_time_s)
            if stop.timesteps is None and stop.episode_return is None and stop.time_s is None:
                stop.timesteps = experiment.resolved()["stop_timesteps"]
            summary = train(
                experiment,
                stop,
                args.output,
                args.checkpoint_every,
                args.resume,
                name=args.name,
                keep_checkpoints=args.keep_checkpoints,
            )
            print(
                f"result: {args.output / 'result.json'} (return {summary['episode_return_mean']}, "
                f"{summary['env_steps']:,} steps in {summary['wall_s']:.0f} s)"
            )
        elif args.command == "tune":
            from app.tune_search import parse_search, run_search

            experiment = _experiment(args)
            stop_timesteps = args.stop_timesteps or experiment.resolved()["stop_timesteps"]
            summary = run_search(
                experiment,
                parse_search(args.search),
                args.num_samples,
                args.scheduler,
                args.max_concurrent,
                stop_timesteps,
                args.output,
                resume=args.resume,
                perturbation_interval=args.perturbation_interval,
            )
            print(
                f"best: {summary.get('best_params')} return {summary.get('best_episode_return_mean')} "
                f"checkpoint {summary.get('checkpoint')} ({args.output / 'best_config.json'})"
            )
        elif args.command == "evaluate":
            from app.evaluate import evaluate, format_report
            from app.policy.export import check_checkpoint, shipped_policy

            shipped = shipped_policy(args.checkpoint) if args.checkpoint is not None else None
            if shipped is not None:  # a model directory: its exported policy; the report goes under runs/
                args.checkpoint, args.policy = None, shipped
            elif args.checkpoint is not None:
                check_checkpoint(args.checkpoint)
            env_overrides = _env_overrides(args.set)
            if shipped is not None:
                output = args.output or Path("runs") / f"evaluate-{shipped.parent.name}" / "evaluation.json"
            elif isinstance(args.policy, str):
                output = args.output or Path("runs") / f"evaluate-{args.policy}" / "evaluation.json"
            else:
                output = args.output or (args.checkpoint or args.policy).parent / "evaluation.json"
            report = evaluate(
                args.checkpoint,
                args.episodes,
                args.deterministic,
                args.video,
                args.seed,
                args.policy,
                output,
                env_overrides=env_overrides,
                expected_env=args.env,
            )
            print(format_report(report))
            print(f"report: {output}")
        elif args.command == "export":
            from app.policy.export import check_checkpoint, export_policy, sidecar_path

            check_checkpoint(args.checkpoint)
            overrides = _env_overrides(args.set, "export")
            spec = export_policy(args.checkpoint, args.format, args.out, not args.stochastic, overrides)
            print(f"exported {spec['env']} policy: {args.out} (sidecar {sidecar_path(args.out)})")
        elif args.command == "average":
            from app.policy.average import average_checkpoints

            out = average_checkpoints(args.checkpoint, args.out)
            print(f"averaged {len(args.checkpoint)} checkpoints' weights: {out}")
        elif args.command == "serve":
            from app.policy.export import check_checkpoint
            from app.policy.serve import serve_policy

            if args.checkpoint.suffix == ".onnx":
                _onnx_path(str(args.checkpoint))
            else:
                check_checkpoint(args.checkpoint)
            serve_policy(args.checkpoint, args.host, args.port, args.max_batch_size, args.batch_wait_ms / 1000.0)
    except argparse.ArgumentTypeError as err:
        print(f"drover: error: {err}", file=sys.stderr)
        return 2
    except UsageError as err:
        print(f"drover: error: {err}", file=sys.stderr)
        return 2
    except TrainingFailed as err:
        print(f"drover: error: {err}", file=sys.stderr)
        return 1
    return 0
