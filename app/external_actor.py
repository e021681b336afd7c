"""An actor outside the Ray cluster (a stand-in for a robot or a car collecting real-world data).

It is a plain Python process: it pulls the newest weights and connector states from the Redis sample
queue, rebuilds the env, connectors and RLModule the learner uses (from the weights message's
``experiment`` section), samples with Drover's ``VectorEnvRunner`` (RLlib's ``SingleAgentEnvRunner``;
no Ray cluster is joined) and pushes each ``sample()`` call's episode chunks back onto the queue, where
the learner trains on them alongside the Ray env runners' samples. Weights are re-pulled before each
``sample()`` when a newer version is published. Nothing it receives is unpickled
(``algorithms.transport.trajectory_codec``).

    export REDIS_PASSWORD=...   # or --redis-password-file FILE; never on the command line (ps shows it)
    drover train --env Spider-v0 --sample-queue redis://127.0.0.1:6379/0
    python -m app.external_actor --sample-queue redis://127.0.0.1:6379/0

With ``--policy FILE.onnx`` (``drover export --stochastic``) it acts with the exported file instead of the
published weights, still pushing trajectories with their behaviour log-probabilities
(``app.policy.exported_sampler`` says what is taken from the graph for V-trace).

Ctrl-C / SIGTERM stops it after the current ``sample()`` call.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

from app.cli import _number, _Parser


def _runner_state(message: dict[str, Any]) -> dict[str, Any]:
    from ray.rllib.core import (
        COMPONENT_ENV_TO_MODULE_CONNECTOR,
        COMPONENT_MODULE_TO_ENV_CONNECTOR,
        COMPONENT_RL_MODULE,
        DEFAULT_MODULE_ID,
    )
    from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO

    connectors = message["connectors"]
    return {
        COMPONENT_RL_MODULE: {DEFAULT_MODULE_ID: message["module"]},
        COMPONENT_ENV_TO_MODULE_CONNECTOR: connectors.get(COMPONENT_ENV_TO_MODULE_CONNECTOR, {}),
        COMPONENT_MODULE_TO_ENV_CONNECTOR: connectors.get(COMPONENT_MODULE_TO_ENV_CONNECTOR, {}),
        WEIGHTS_SEQ_NO: int(message["weights_version"]),
    }


def config_from_runner_spec(spec: dict[str, Any], num_envs: int | None = None):
    """A local (``num_env_runners=0``) ``VTracePPOConfig`` matching ``algorithms.transport.runner_spec``."""
    from algorithms import VTracePPOConfig

    return (
        VTracePPOConfig()
        .environment(spec["env"], env_config=spec["env_config"])
        .env_runners(
            num_env_runners=0,
            num_envs_per_env_runner=num_envs or spec["num_envs_per_env_runner"],
            rollout_fragment_length=spec["rollout_fragment_length"],
        )
        .training(**spec["training"])
        .rl_module(model_config=spec["model_config"])
    )


def run(
    url: str,
    prefix: str = "drover",
    max_steps: int | None = None,
    num_envs: int | None = None,
    wait_s: float = 300.0,
    report_every_s: float = 5.0,
    policy: Path | None = None,
    password_file: str | None = None,
    env_modules: tuple[str, ...] | list[str] = (),
) -> dict[str, Any]:
    """Sample until ``max_steps`` env steps (or a signal); returns a summary. With ``policy`` (a stochastic
    ``drover export``), act with that file instead of the published weights (``app.policy.exported_sampler``)."""
    import envs  # noqa: F401  (registers Spider-v0 / Driving-v0)
    from algorithms.sampling.env_runner import VectorEnvRunner
    from algorithms.transport.redis_queue import RedisSampleQueue
    from algorithms.transport.trajectory_codec import encode_episodes
    from envs.user_envs import ensure_registered

    queue = RedisSampleQueue(url, prefix=prefix, password_file=password_file)
    stop: dict[str, str | None] = {"signal": None}

    def handle(signum, frame):
        stop["signal"] = signal.Signals(signum).name

    previous = {s: signal.signal(s, handle) for s in (signal.SIGINT, signal.SIGTERM)}
    deadline = time.monotonic() + wait_s
    message = queue.fetch_weights()
    while message is None and stop["signal"] is None:
        if time.monotonic() > deadline:
            raise TimeoutError(f"no weights published under {prefix}:weights on {queue.url} within {wait_s:.0f} s")
        time.sleep(1.0)
        message = queue.fetch_weights()
    if message is None:
        return {"env_steps": 0, "stopped": stop["signal"]}

    spec = message["experiment"]
    env_modules = tuple(env_modules)
    module = spec["env"].partition(":")[0] if ":" in spec["env"] else None
    if module is not None and module not in env_modules:  # never import what a message names
        raise ValueError(f"the learner trains {spec['env']!r}: pass --env-module {module} to build it here")
    ensure_registered(spec["env"], env_modules)
    runner: Any
    if policy is None:
        runner = VectorEnvRunner(config=config_from_runner_spec(spec, num_envs))
        runner.set_state(_runner_state(message))
        version = int(message["weights_version"])
    else:
        from app.policy.exported_sampler import ExportedPolicySampler

        runner = ExportedPolicySampler(
            policy, num_envs or spec["num_envs_per_env_runner"], spec["rollout_fragment_length"]
        )
        if runner.policy.spec["env"] != spec["env"]:
            runner.stop()
            raise ValueError(
                f"--policy {policy}: exported for {runner.policy.spec['env']}, the learner trains {spec['env']}"
            )
        version = runner.version
    source = f"external:{socket.gethostname()}:{os.getpid()}"
    steps = dropped = 0
    start = last_report = time.monotonic()
    print(f"external actor: {spec['env']}, weights v{version}, pushing to {queue.url}", flush=True)
    try:
        while stop["signal"] is None and (max_steps is None or steps < max_steps):
            newer = queue.fetch_weights(newer_than=version) if policy is None else None
            if newer is not None:
                runner.set_state(_runner_state(newer))
                version = int(newer["weights_version"])
            episodes = runner.sample()
            n = sum(len(e) for e in episodes)
            dropped += queue.push(encode_episodes(episodes, version, source), n)
            steps += n
            now = time.monotonic()
            if now - last_report >= report_every_s:
                ret = runner.get_metrics().get("episode_return_mean", float("nan"))
                print(
                    f"external actor: {steps:,} steps | {steps / (now - start):,.0f} steps/s | weights v{version} "
                    f"| return {ret:.1f} | dropped {dropped:,}",
                    flush=True,
                )
                last_report = now
    finally:
        runner.stop()
        queue.close()
        for s, h in previous.items():
            signal.signal(s, h)
    return {"env_steps": steps, "weights_version": version, "dropped_steps": dropped, "stopped": stop["signal"]}


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(
        prog="python -m app.external_actor", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sample-queue", required=True, metavar="redis[s]://HOST:PORT/DB")
    parser.add_argument("--redis-password-file", metavar="FILE", help="first line: the password (else $REDIS_PASSWORD)")
    parser.add_argument("--prefix", default="drover", help="Redis key prefix (the learner's redis_key_prefix)")
    parser.add_argument("--max-steps", type=_number("--max-steps", int, 1), help="stop after this many env steps")
    parser.add_argument("--num-envs", type=_number("--num-envs", int, 1), help="envs stepped in this process")
    parser.add_argument(
        "--wait-s", type=_number("--wait-s", float, 0.0), default=300.0, help="how long to wait for the first weights"
    )
    parser.add_argument(
        "--env-module", action="append", default=[], metavar="MODULE", help="import MODULE (it defines the env)"
    )
    parser.add_argument("--policy", type=Path, help="act with this stochastic export (drover export --stochastic)")
    args = parser.parse_args(argv)
    from algorithms.transport.redis_queue import check_redis_url

    try:
        check_redis_url(args.sample_queue, args.redis_password_file)
    except ValueError as err:
        print(f"external_actor: error: --sample-queue: {err}", file=sys.stderr)
        return 2
    if args.policy is not None:
        sidecar = args.policy.with_name(args.policy.name + ".json")
        if not (args.policy.is_file() and args.policy.suffix == ".onnx" and sidecar.is_file()):
            print(
                f"external_actor: error: --policy {str(args.policy)!r}: expected a FILE.onnx (with its sidecar "
                "FILE.onnx.json) written by drover export",
                file=sys.stderr,
            )
            return 2
        if json.loads(sidecar.read_text()).get("deterministic", True):
            print(
                f"external_actor: error: --policy {str(args.policy)!r}: a deterministic export; V-trace needs the "
                "behaviour log-probabilities of a sampling policy (drover export --stochastic)",
                file=sys.stderr,
            )
            return 2
    summary = run(
        args.sample_queue,
        args.prefix,
        args.max_steps,
        args.num_envs,
        args.wait_s,
        policy=args.policy,
        password_file=args.redis_password_file,
        env_modules=args.env_module,
    )
    print(f"external actor: done, {summary['env_steps']:,} env steps pushed", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
