"""Soak test (not a test: half an hour, and it kills processes): a long ``drover train`` run on a flaky
CartPole (``--env tests.algorithms.flaky_env:make``: ``step()`` raises with probability ``--raise-p``, an
observation entry is NaN with probability ``--nan-p``) whose env runner gets ``kill -9`` every
``--kill-every-s`` seconds.

Every ``--sample-s`` seconds it records the RSS of each process of *this* run (the driver and its
descendants: GCS, raylet, agents, the env runner, Ray's idle workers), and the run's progress row. The
report: env steps, restarts, env-step failures, non-finite steps, skipped updates, the return over time
(does learning go on?), and per process kind the RSS after warm-up against the RSS at the end (growth <
10 % is flat). Writes ``bench/results/soak.json`` and ``bench/results/soak.png``.

    python bench/soak.py [--minutes 30] [--kill-every-s 180] [--raise-p 0.01] [--nan-p 0.001]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))
from drills import ROOT, TINY, _rows, _stop, _train  # noqa: E402

RESULTS = ROOT / "bench" / "results"
WARM_UP = 0.2  # the first fifth of the run is warm-up: RSS growth is measured from its end


def _kind(proc: psutil.Process, driver_pid: int) -> str:
    """A short name for a process of the run: ``driver``, ``VectorEnvRunner``, ``raylet``, ..."""
    if proc.pid == driver_pid:
        return "driver"
    try:
        title = " ".join(proc.cmdline())
    except psutil.Error:
        return "gone"
    for name in ("VectorEnvRunner", "EnvRunnerStateServer", "gcs_server", "raylet", "DashboardAgent", "IDLE"):
        if name in title:
            return name
    scripts = [Path(part).name for part in title.split() if part.endswith(".py")]  # Ray's helper processes
    return f"{proc.name()} {scripts[0]}" if scripts else proc.name()


def _rss(driver: psutil.Process) -> dict[str, float]:
    """MB of resident memory per process kind (summed over processes of a kind)."""
    out: dict[str, float] = defaultdict(float)
    for proc in [driver, *driver.children(recursive=True)]:
        try:
            out[_kind(proc, driver.pid)] += proc.memory_info().rss / 2**20
        except psutil.Error:
            continue
    return dict(out)


def _growth(series: list[tuple[float, float]], duration_s: float) -> dict[str, float] | None:
    """RSS at the end of warm-up vs at the end (means over a tenth of the run each)."""
    warm = [mb for t, mb in series if WARM_UP * duration_s <= t < (WARM_UP + 0.1) * duration_s]
    end = [mb for t, mb in series if t >= 0.9 * duration_s]
    if not warm or not end:
        return None
    start_mb, end_mb = sum(warm) / len(warm), sum(end) / len(end)
    return {"after_warm_up_mb": round(start_mb, 1), "end_mb": round(end_mb, 1), "growth": end_mb / start_mb - 1}


def soak(minutes: float, kill_every_s: float, raise_p: float, nan_p: float, sample_s: float, tmp: Path) -> dict:
    duration_s = 60.0 * minutes
    out = tmp / "soak"
    env_config = [f"env.raise={raise_p}", f"env.nan_obs={nan_p}"]  # unseeded: the sub-envs fail independently
    os.environ["PYTHONPATH"] = f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"  # the runners import tests/
    proc = _train(
        ["--env", "tests.algorithms.flaky_env:make", "--seed", "0", "--stop-time-s", str(duration_s)]
        + ["--output", str(out), "--set", *TINY, *env_config],
        tmp / "soak.log",
    )
    driver = psutil.Process(proc.pid)
    rss: dict[str, list[tuple[float, float]]] = defaultdict(list)
    kills: list[dict[str, Any]] = []
    curve: list[tuple[float, int, float | None]] = []
    start = next_kill = time.time()
    next_kill += kill_every_s
    try:
        while proc.poll() is None:
            time.sleep(sample_s)
            t = time.time() - start
            for kind, mb in _rss(driver).items():
                rss[kind].append((round(t, 1), round(mb, 1)))
            rows = _rows(out / "progress.csv")
            if rows:
                ret = float(rows[-1]["episode_return_mean"])
                curve.append((round(t, 1), int(rows[-1]["env_steps"]), ret if ret == ret else None))
            if time.time() >= next_kill:
                runners = [p for p in driver.children(recursive=True) if _kind(p, driver.pid) == "VectorEnvRunner"]
                if len(runners) == 1:
                    runners[0].kill()
                    kills.append({"t_s": round(t, 1), "env_steps": curve[-1][1] if curve else 0})
                    next_kill = time.time() + kill_every_s
        proc.wait()
    finally:
        _stop(proc)
    result = json.loads((out / "result.json").read_text())
    keys = ("exit_code", "env_steps", "env_runner_restarts", "env_step_failures", "non_finite_env_steps")
    return {
        "minutes": minutes,
        "kill_every_s": kill_every_s,
        "raise_p": raise_p,
        "nan_p": nan_p,
        **{k: result.get(k) for k in keys[1:]},
        keys[0]: proc.returncode,
        "skipped_updates": result.get("skipped_updates"),
        "final_episode_return_mean": result["episode_return_mean"],
        "best_episode_return_mean": result["best_episode_return_mean"],
        "kills": kills,
        "rss_growth": {kind: _growth(series, duration_s) for kind, series in rss.items()},
        "rss_mb": dict(rss),
        "curve": curve,
        "wall_s": result["wall_s"],
    }


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for kind, series in sorted(report["rss_mb"].items()):
        if series:
            top.plot([t / 60 for t, _ in series], [mb for _, mb in series], label=kind)
    top.set_ylabel("RSS (MB)")
    top.legend(fontsize=7, ncol=2)
    points = [(t, r) for t, _, r in report["curve"] if r is not None]
    bottom.plot([t / 60 for t, _ in points], [r for _, r in points])
    for kill in report["kills"]:
        for ax in (top, bottom):
            ax.axvline(kill["t_s"] / 60, color="grey", lw=0.5, ls=":")
    bottom.set_xlabel("minutes (dotted: env runner kill -9)")
    bottom.set_ylabel("episode return (mean)")
    fig.suptitle(f"soak: flaky CartPole, raise p={report['raise_p']}, NaN p={report['nan_p']}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--kill-every-s", type=float, default=180.0)
    parser.add_argument("--raise-p", type=float, default=0.01)
    parser.add_argument("--nan-p", type=float, default=0.001)
    parser.add_argument("--sample-s", type=float, default=10.0)
    parser.add_argument("--output", type=Path, default=RESULTS / "soak.json")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="drover-soak-") as tmp:
        report = soak(args.minutes, args.kill_every_s, args.raise_p, args.nan_p, args.sample_s, Path(tmp))
    report["machine"] = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=1) + "\n")
    plot(report, args.output.with_suffix(".png"))
    summary = {k: v for k, v in report.items() if k not in ("rss_mb", "curve")}
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
