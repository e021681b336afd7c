"""``drover`` command line: argument parsing and one-line errors (exit 2) before Ray starts."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.experiment import Experiment, UsageError, parse_overrides
from app.presets import PRESETS

TRAIN_EXAMPLES = """examples:
  drover train --env Spider-v0 --stop-time-s 540
  drover train --env CartPole-v1 --stop-return 450 --output runs/cartpole
  drover train --env Driving-v0 --preset discrete-controls --num-env-runners 4 --set lr=1e-4 env.friction=0.8
  drover train --env Spider-v0 --resume runs/spider/checkpoints/final --stop-timesteps 2000000
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        self.exit(2, f"drover: error: {message}\n")


def _number(name: str, kind: type, minimum: float, inclusive: bool = True):
    """An argparse type: ``kind`` (int or float) at least (or above) ``minimum``, else a one-line error."""
    bound = f">= {minimum}" if inclusive else f"> {minimum}"
    expected = f"expected {'an integer' if kind is int else 'a number'} {bound}"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: {expected}") from None
        if value < minimum or (value == minimum and not inclusive):
            raise argparse.ArgumentTypeError(f"{name} {text!r}: {expected}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="drover", description="Drover: asynchronous V-trace PPO training on Ray RLlib.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    t = sub.add_parser("train", help="train an agent", epilog=TRAIN_EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    t.add_argument("--env", required=True, choices=list(PRESETS), help="environment name")
    t.add_argument("--preset", default="default", help="preset name (see app/presets.py)")
    t.add_argument("--stop-timesteps", type=_number("--stop-timesteps", int, 1), help="env steps budget")
    t.add_argument("--stop-return", type=float, help="stop once the mean episode return reaches this")
    t.add_argument(
        "--stop-time-s", type=_number("--stop-time-s", float, 0.0, inclusive=False), help="wall-clock budget in seconds"
    )
    t.add_argument("--num-env-runners", type=_number("--num-env-runners", int, 1), default=1)
    t.add_argument("--num-envs-per-runner", type=_number("--num-envs-per-runner", int, 1))
    t.add_argument("--num-learners", type=_number("--num-learners", int, 0), default=0,
                   help="0: one learner in the driver process; N: N remote learners (DDP)")  # fmt: skip
    t.add_argument("--seed", type=int)
    t.add_argument("--output", type=Path, default=Path("runs/latest"), help="results directory")
    t.add_argument("--checkpoint-every", type=_number("--checkpoint-every", int, 0), default=10,
                   help="iterations between checkpoints (0: only the final one)")  # fmt: skip
    t.add_argument("--resume", type=Path, help="checkpoint directory to continue from")
    t.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="overrides: training settings (lr=1e-4), env.KEY, model.KEY, env_runners.KEY")  # fmt: skip
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "train":
            from app.train import StopConditions, train

            experiment = Experiment(
                env=args.env,
                preset=args.preset,
                seed=args.seed,
                num_env_runners=args.num_env_runners,
                num_envs_per_runner=args.num_envs_per_runner,
                num_learners=args.num_learners,
                overrides=parse_overrides(args.set),
            )
            stop = StopConditions(args.stop_timesteps, args.stop_return, args.stop_time_s)
            if stop.timesteps is None and stop.episode_return is None and stop.time_s is None:
                stop.timesteps = experiment.resolved()["stop_timesteps"]
            summary = train(experiment, stop, args.output, args.checkpoint_every, args.resume)
            print(f"result: {args.output / 'result.json'} (return {summary['episode_return_mean']}, "
                  f"{summary['env_steps']:,} steps in {summary['wall_s']:.0f} s)")  # fmt: skip
    except UsageError as err:
        print(f"drover: error: {err}", file=sys.stderr)
        return 2
    return 0
