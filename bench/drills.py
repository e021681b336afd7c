"""Fault drills on a real ``drover train`` run (not a test: minutes, and it kills processes).

- ``kills``: CartPole-v1 with one env runner; every ``--every-s`` seconds the runner process of *this*
  run (a descendant of its process) gets ``kill -9``, ``--kills`` times. Reported: the restarts the run
  counted, the env steps and the return at each kill and at the end (does learning go on?), the wall time.
- ``redis``: the same run over a Redis queue (a password-protected ``redis-server`` on loopback, the one
  ``make test`` installs); the server is stopped for ``--outage-s`` seconds and started again (empty:
  no persistence, so no message can be trained twice). Reported: the env steps that went through Ray
  during the outage, the Redis steps before and after, and how long Redis took to carry samples again.

Writes ``bench/results/drills.json``.

    python bench/drills.py [--drill kills redis] [--kills 10] [--every-s 12] [--outage-s 20]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results" / "drills.json"
TINY = ["model.actor_hiddens=[32]", "model.critic_hiddens=[32]"]


def _train(args: list[str], log: Path) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    return subprocess.Popen(
        [sys.executable, "-m", "app", "train", *args],
        cwd=ROOT,
        env=env,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _rows(progress: Path) -> list[dict[str, str]]:
    try:
        return list(csv.DictReader(progress.open()))
    except OSError:
        return []


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def drill_kills(kills: int, every_s: float, tmp: Path) -> dict[str, Any]:
    out = tmp / "kills"
    steps = 50_000 + kills * 40_000
    proc = _train(
        ["--env", "CartPole-v1", "--seed", "0", "--stop-timesteps", str(steps), "--output", str(out), "--set", *TINY],
        tmp / "kills.log",
    )
    events = []
    start = time.time()
    try:
        while proc.poll() is None and len(events) < kills:
            time.sleep(every_s)
            rows = _rows(out / "progress.csv")
            own = psutil.Process(proc.pid).children(recursive=True)  # this run's processes only
            runners = [p for p in own if "VectorEnvRunner" in " ".join(p.cmdline())]
            if not rows or len(runners) != 1:
                continue  # not started yet, or still restarting
            runners[0].kill()
            last = rows[-1]
            ret = float(last["episode_return_mean"])
            events.append(
                {
                    "t_s": round(time.time() - start, 1),
                    "env_steps": int(last["env_steps"]),
                    "episode_return_mean": ret if ret == ret else None,  # NaN (no episode yet) → null
                }
            )
        proc.wait(timeout=1800)
    finally:
        _stop(proc)
    result = json.loads((out / "result.json").read_text())
    return {
        "kills": len(events),
        "every_s": every_s,
        "exit_code": proc.returncode,
        "restarts_counted": result["env_runner_restarts"],
        "at_kills": events,
        "final_env_steps": result["env_steps"],
        "final_episode_return_mean": result["episode_return_mean"],
        "best_episode_return_mean": result["best_episode_return_mean"],
        "wall_s": result["wall_s"],
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _redis(port: int, password: str) -> subprocess.Popen:
    binary = Path(sys.executable).parent / "redis-server"
    proc = subprocess.Popen(
        [str(binary), "--port", str(port), "--bind", "127.0.0.1", "--requirepass", password, "--save", ""]
        + ["--appendonly", "no"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    time.sleep(1.0)
    return proc


def drill_redis(outage_s: float, tmp: Path) -> dict[str, Any]:
    import redis

    port, password = _free_port(), secrets.token_hex(16)
    server = _redis(port, password)
    out = tmp / "redis"
    os.environ["REDIS_PASSWORD"] = password  # the run gets it from its environment, not its command line
    proc = _train(
        ["--env", "CartPole-v1", "--seed", "0", "--stop-time-s", str(60 + outage_s), "--output", str(out)]
        + ["--sample-queue", f"redis://127.0.0.1:{port}/0", "--set", *TINY, "redis_retry_s=1.0"],
        tmp / "redis.log",
    )
    client = redis.Redis(host="127.0.0.1", port=port, password=password)
    try:
        time.sleep(40)
        before = _rows(out / "progress.csv")[-1]
        server.terminate()
        server.wait()
        down_at = time.time()
        time.sleep(outage_s)
        during = _rows(out / "progress.csv")[-1]
        server = _redis(port, password)
        up_at = time.time()
        back_after, base = None, None
        while proc.poll() is None and time.time() - up_at < 60:  # the run's pushes and pops reach Redis again
            try:
                processed = int(client.info("stats")["total_commands_processed"])
                if base is None:
                    base = processed
                elif processed - base > 10:
                    back_after = round(time.time() - up_at, 1)
                    break
            except redis.ConnectionError:
                pass
            time.sleep(0.2)
        proc.wait(timeout=600)
    finally:
        _stop(proc)
        server.terminate()
        server.wait()
    result = json.loads((out / "result.json").read_text())
    return {
        "outage_s": round(up_at - down_at, 1),
        "exit_code": proc.returncode,
        "env_steps_before": int(before["env_steps"]),
        "env_steps_at_end_of_outage": int(during["env_steps"]),
        "redis_busy_again_after_s": back_after,
        "final_env_steps": result["env_steps"],
        "final_episode_return_mean": result["episode_return_mean"],
        "wall_s": result["wall_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--drill", nargs="*", default=["kills", "redis"], choices=["kills", "redis"])
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--every-s", type=float, default=12.0)
    parser.add_argument("--outage-s", type=float, default=20.0)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="drover-drills-") as tmp:
        if "kills" in args.drill:
            results["kills"] = drill_kills(args.kills, args.every_s, Path(tmp))
            print(json.dumps(results["kills"], indent=2), flush=True)
        if "redis" in args.drill:
            results["redis"] = drill_redis(args.outage_s, Path(tmp))
            print(json.dumps(results["redis"], indent=2), flush=True)
    results["machine"] = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
