"""Serving latency and throughput of exported Spider-v0 and Driving-v0 policies (not a test).

For each env, one policy with the preset's network (``app/presets.py``; the weights of a fresh module
unless ``--checkpoint ENV=DIR`` names a trained one: the cost does not depend on the weights) is
measured three ways in the same run:

- ``rlmodule``: the RLModule's ``forward_inference`` on one (already flattened, normalised) observation;
- ``onnxruntime``: one ``InferenceSession.run`` on one raw observation (flattening, filter and action
  post-processing inside the graph);
- ``serve``: ``drover serve`` on a loopback port, 1, 8 and 64 concurrent clients (asyncio + aiohttp in
  this process, one observation per ``POST /act``; Serve batches concurrent requests).

Each row: p50 / p99 latency per action and actions per second over ``--seconds`` seconds; a ``serve`` row
also has where the CPU went meanwhile (cores busy: this client process, the whole ``drover serve`` process
tree, and its busiest process, e.g. the replica whose event loop parses every request). Writes
``bench/results/serve_latency.json`` and prints a markdown table.

    python bench/serve_latency.py [--seconds 10] [--checkpoint Spider-v0=runs/spider/checkpoints/final]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "serve_latency.json"
ROOT = Path(__file__).resolve().parent.parent
ENVS = ("Spider-v0", "Driving-v0")
CLIENTS = (1, 8, 64)


def _policy_file(env_name: str, checkpoint: Path | None, out: Path) -> tuple[Path, Any]:
    """Export the policy to ``out``; returns it and the RLModule (for the direct forward)."""
    from ray.rllib.utils.spaces.space_utils import flatten_space

    from algorithms.vtrace_ppo.rl_module import ActorCriticModule
    from app.policy.export import export_policy, load_checkpoint, sidecar, sidecar_path, write_graph
    from app.policy.graph import ObsFilter, PolicyGraph
    from app.presets import get_preset

    if checkpoint is not None:
        export_policy(checkpoint, "onnx", out)
        return out, load_checkpoint(checkpoint).module
    preset = get_preset(env_name)
    experiment = {"env": env_name, "env_config": preset["env_config"]}
    env = gym.make(env_name, **preset["env_config"])
    dim = int(sum(gym.spaces.flatdim(s) for s in flatten_space(env.observation_space)))
    flat = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
    module = ActorCriticModule(
        observation_space=flat, action_space=env.action_space, inference_only=True, model_config=preset["model"]
    )
    obs_filter = (
        ObsFilter(np.zeros(dim), np.ones(dim), 10.0) if preset["training"].get("normalize_observations") else None
    )
    graph = PolicyGraph(
        module.actor, getattr(module, "log_std", None), env.observation_space, env.action_space, obs_filter
    ).eval()
    env.close()
    write_graph(graph, "onnx", out)
    sidecar_path(out).write_text(json.dumps(sidecar(graph, "onnx", out, experiment, None)))
    return out, module


def _observations(env_name: str, env_config: dict[str, Any], n: int) -> list[Any]:
    env = gym.make(env_name, **env_config)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    out = []
    while len(out) < n:
        out.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return out


def _row(env: str, path: str, clients: int, latencies: list[float], wall: float) -> dict[str, Any]:
    ms = np.asarray(latencies) * 1000.0
    return {
        "env": env,
        "path": path,
        "clients": clients,
        "requests": len(ms),
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
        "actions_per_s": round(len(ms) / wall, 1),
    }


def _direct(call, seconds: float) -> tuple[list[float], float]:
    latencies: list[float] = []
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        t = time.perf_counter()
        call()
        latencies.append(time.perf_counter() - t)
    return latencies, time.perf_counter() - start


async def _clients(url: str, bodies: list[bytes], clients: int, seconds: float) -> tuple[list[float], float]:
    import aiohttp

    latencies: list[float] = []
    deadline = time.perf_counter() + seconds
    connector = aiohttp.TCPConnector(limit=clients)
    async with aiohttp.ClientSession(connector=connector) as session:

        async def client(k: int) -> None:
            i = k
            while time.perf_counter() < deadline:
                t = time.perf_counter()
                async with session.post(
                    url, data=bodies[i % len(bodies)], headers={"Content-Type": "application/json"}
                ) as response:
                    await response.read()
                    if response.status != 200:
                        raise RuntimeError(f"HTTP {response.status}")
                latencies.append(time.perf_counter() - t)
                i += clients

        start = time.perf_counter()
        await asyncio.gather(*(client(k) for k in range(clients)))
    return latencies, time.perf_counter() - start


def _cpu_seconds(root: Any) -> dict[int, tuple[str, float]]:
    """pid → (process title, user + system CPU seconds) for ``root`` (a psutil.Process) and its descendants."""
    import psutil

    out = {}
    for proc in [root, *root.children(recursive=True)]:
        try:
            times = proc.cpu_times()
            command = (proc.cmdline() or [proc.name()])[0].split()[0]
            title = "drover serve" if proc.pid == root.pid else Path(command).name
            out[proc.pid] = (title, times.user + times.system)
        except psutil.Error:
            continue
    return out


def _cpu_split(root: Any, run) -> tuple[Any, dict[str, Any]]:
    """``run()``'s result, and the cores it kept busy: this process, ``root``'s tree, its busiest process."""
    before, client = _cpu_seconds(root), time.process_time()
    start = time.perf_counter()
    result = run()
    wall = time.perf_counter() - start
    after, client = _cpu_seconds(root), time.process_time() - client
    used = {pid: (name, t - before[pid][1]) for pid, (name, t) in after.items() if pid in before}
    name, busiest = max(used.values(), key=lambda v: v[1], default=("", 0.0))
    return result, {
        "client_cpu_cores": round(client / wall, 2),
        "server_cpu_cores": round(sum(t for _, t in used.values()) / wall, 2),
        "busiest_server_process": name,
        "busiest_server_process_cores": round(busiest / wall, 2),
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(policy: Path, port: int, batch_wait_ms: float, log: Path) -> subprocess.Popen:
    command = ["serve", "--checkpoint", str(policy), "--port", str(port), "--batch-wait-ms", str(batch_wait_ms)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "app", *command],
        cwd=ROOT,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    deadline = time.time() + 180
    while time.time() < deadline:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2) as r:
                if r.status == 200:
                    return proc
        except OSError:
            if proc.poll() is not None:
                break
        time.sleep(1)
    os.killpg(proc.pid, signal.SIGKILL)
    raise SystemExit(f"drover serve did not come up: {log.read_text()[-2000:]}")


def measure(
    env_name: str, checkpoint: Path | None, seconds: float, batch_wait_ms: float, tmp: Path
) -> list[dict[str, Any]]:
    import torch

    from app.policy.onnx_policy import OnnxPolicy, to_json

    torch.set_num_threads(1)
    policy_file, module = _policy_file(env_name, checkpoint, tmp / f"{env_name}.onnx")
    policy = OnnxPolicy(policy_file)
    observations = _observations(env_name, policy.spec["env_config"], 256)
    rows = []
    feeds = [policy.batch_inputs([o]) for o in observations]
    flat = [torch.from_numpy(policy.run(f)["observation"]) for f in feeds]
    it = iter(range(10**9))
    with torch.no_grad():
        latencies, wall = _direct(lambda: module.forward_inference({"obs": flat[next(it) % len(flat)]}), seconds)
    rows.append(_row(env_name, "rlmodule", 1, latencies, wall))
    latencies, wall = _direct(lambda: policy.session.run(None, feeds[next(it) % len(feeds)]), seconds)
    rows.append(_row(env_name, "onnxruntime", 1, latencies, wall))
    bodies = [json.dumps({"observation": to_json(o)}).encode() for o in observations]
    port = _free_port()
    proc = _serve(policy_file, port, batch_wait_ms, tmp / f"{env_name}-serve.log")
    try:
        url = f"http://127.0.0.1:{port}/act"
        asyncio.run(_clients(url, bodies, 8, 2.0))  # warm-up
        import psutil

        server = psutil.Process(proc.pid)
        for clients in CLIENTS:
            run = lambda n=clients: asyncio.run(_clients(url, bodies, n, seconds))  # noqa: E731
            (latencies, wall), cpu = _cpu_split(server, run)
            rows.append(_row(env_name, "serve", clients, latencies, wall) | cpu)
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
    return rows


def markdown_table(rows: list[dict[str, Any]]) -> str:
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/report.py renders the same table in docs/
    from report import serve_latency_rows

    return "\n".join(serve_latency_rows(rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="measuring time per row")
    parser.add_argument("--envs", nargs="*", default=list(ENVS), choices=ENVS)
    parser.add_argument("--checkpoint", nargs="*", default=[], metavar="ENV=DIR", help="trained checkpoints to use")
    parser.add_argument("--batch-wait-ms", type=float, default=2.0, help="drover serve --batch-wait-ms")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    checkpoints = dict(item.split("=", 1) for item in args.checkpoint)
    import envs  # noqa: F401  (registers Spider-v0 / Driving-v0)

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="drover-serve-bench-") as tmp:
        for env_name in args.envs:
            checkpoint = Path(checkpoints[env_name]) if env_name in checkpoints else None
            rows += measure(env_name, checkpoint, args.seconds, args.batch_wait_ms, Path(tmp))
            print(markdown_table(rows), flush=True)
    goals = {}
    for env_name in args.envs:
        serve = {r["clients"]: r for r in rows if r["env"] == env_name and r["path"] == "serve"}
        goals[env_name] = {
            "batching_gain_64_vs_1": round(serve[64]["actions_per_s"] / serve[1]["actions_per_s"], 2),
            "p99_ms_1_client": serve[1]["p99_ms"],
        }
    machine = {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "seconds": args.seconds,
        "batch_wait_ms": args.batch_wait_ms,
        "trained_checkpoints": sorted(checkpoints),
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps({"results": rows, "goals": goals, "machine": machine}, indent=2))
    print(markdown_table(rows))
    print(json.dumps(goals))


if __name__ == "__main__":
    main()
