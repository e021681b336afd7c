"""drover train --resume: refused for another env or settings before Ray starts; a resumed run carries on
at the return it had (the weights, the connector state and the step count come back)."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import sys
from pathlib import Path

import pytest

from app.cli import main
from tests.app.test_cli import _drover

TINY = ["model.actor_hiddens=[32]", "model.critic_hiddens=[32]"]


def _run(args: list[str], timeout: float = 300) -> str:
    proc = _drover(args)
    try:
        stdout, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stdout[-3000:]
    return stdout


def _latest_row(path: Path) -> dict | None:
    try:
        rows = list(csv.DictReader(open(path)))
    except OSError:
        return None
    return rows[-1] if rows else None


def _returns(rows: list[dict]) -> list[float]:
    return [float(r["episode_return_mean"]) for r in rows]


def _kill_the_runner_once(proc, progress: Path, after_steps: int, timeout: float = 400) -> tuple[float, int]:
    """kill -9 this run's only env runner once it has sampled ``after_steps``; the return and the env
    steps at the kill."""
    import time

    import psutil

    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        row = _latest_row(progress)
        if row and int(row["env_steps"]) > after_steps:
            runners = [
                p
                for p in psutil.Process(proc.pid).children(recursive=True)  # this run's own processes only
                if any("VectorEnvRunner" in part for part in p.cmdline())
            ]
            assert len(runners) == 1, runners
            runners[0].kill()
            return float(row["episode_return_mean"]), int(row["env_steps"])
        time.sleep(0.5)
    raise AssertionError(f"the run never reached {after_steps} env steps")


@pytest.mark.slow
def test_a_killed_runner_is_restarted_and_a_resume_carries_on_at_the_return_it_had(tmp_path, capsys, monkeypatch):
    """kill -9 of the only env runner: RLlib restarts the actor, it rebuilds its env and pulls the current
    weights and filter state, training continues, the restart is reported (bench/drills.py: ten). Then
    ``--resume`` from one of its periodic checkpoints: refused for another env or other settings before
    Ray starts; otherwise it carries on at the return it had (weights, connector state, step count)."""
    first = tmp_path / "first"
    proc = _drover(
        ["train", "--env", "CartPole-v1", "--seed", "0", "--stop-timesteps", "60000", "--output", str(first)]
        + ["--checkpoint-every", "1", "--keep-checkpoints", "100", "--set", *TINY, "normalize_observations=true"]
    )
    try:
        return_at_kill, kill_steps = _kill_the_runner_once(proc, first / "progress.csv", after_steps=20_000)
        stdout, _ = proc.communicate(timeout=400)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stdout[-3000:]
    result = json.loads((first / "result.json").read_text())
    assert result["env_runner_restarts"] >= 1 and result["env_steps"] >= 60_000
    assert "runner restarts" in stdout
    # no learner state lost: right after the restart the policy plays at the level it had (the mean over
    # the ten iterations after the kill: CartPole's return oscillates, and these defaults can still
    # collapse late in a run, which is not the restart's doing), far above random (~22)
    rows = list(csv.DictReader(open(first / "progress.csv")))
    after_kill = [float(r["episode_return_mean"]) for r in rows if int(r["env_steps"]) > kill_steps][:10]
    before_kill = [float(r["episode_return_mean"]) for r in rows if int(r["env_steps"]) <= kill_steps][-5:]
    level = sum(before_kill) / len(before_kill)  # one row swings ×2 (a CI run read 133 at a peak)
    assert sum(after_kill) / len(after_kill) > max(40, 0.5 * level), (return_at_kill, before_kill, after_kill)

    # Resume from the periodic checkpoint (all are kept) whose policy plays best, its level
    # measured on the checkpoint itself (stochastic, as the runners act): this config's CartPole return
    # can halve within two iterations and come back (the learning's doing, not the restore's), so the
    # return of the iterations around a checkpoint is not the level of the policy in it.
    from app.evaluate import evaluate

    levels = {p: evaluate(p, episodes=10)["episode_return_mean"] for p in (first / "checkpoints").glob("iter_*")}
    periodic = max(levels, key=lambda p: levels[p])
    level = levels[periodic]
    assert level > 50, levels  # it learned (random play: ~22)
    at = int(periodic.name.split("_")[1])
    capsys.readouterr()

    # another env or other settings: one line, exit 2, nothing started
    import app.train

    monkeypatch.setattr(app.train, "init_ray", lambda *a, **k: (_ for _ in ()).throw(AssertionError("Ray started")))
    common = [*TINY, "normalize_observations=true"]
    for argv, message in (
        (["--env", "Pendulum-v1"], "env = 'Pendulum-v1' here, 'CartPole-v1' in the checkpoint"),
        (["--env", "CartPole-v1", "--set", *common, "lr=0.1"], "training.lr = 0.1 here"),
        (["--env", "CartPole-v1", "--set", "model.actor_hiddens=[64]", "model.critic_hiddens=[32]"], "model.actor"),
    ):
        with pytest.raises(SystemExit) as exc:
            sys.exit(main(["train", *argv, "--resume", str(periodic), "--stop-timesteps", "10"]))
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2 and message in err and len(err.splitlines()) == 1, err
    monkeypatch.undo()

    second = tmp_path / "second"
    steps_at_checkpoint = int(rows[at - 1]["env_steps"])
    _run(
        ["train", "--env", "CartPole-v1", "--seed", "0", "--resume", str(periodic), "--output", str(second)]
        + ["--stop-timesteps", str(steps_at_checkpoint + 12_000), "--set", *common]  # two iterations or more
    )
    resumed = list(csv.DictReader(open(second / "progress.csv")))
    # The first iteration's episodes are played by the restored weights and filter: far above random,
    # where lost weights play at ~22 and a lost filter no better. Not at the checkpoint's level: the
    # learner's first updates already reach the runners during that iteration, and only episodes shorter
    # than the iteration end in it, so it can read well under half the checkpoint's evaluated return. By
    # the second iteration the long episodes have ended too: that one reads near the level, far above what
    # a fresh start plays in its first iterations (in one CI run the first read so low that the mean of the
    # two fell under half the level, the second well above it).
    # The counters carry on.
    first_two = _returns(resumed)[:2]
    assert first_two[0] > 35 and max(first_two) > 0.5 * min(level, 200), (level, _returns(resumed))
    assert int(resumed[0]["env_steps"]) > steps_at_checkpoint  # the step count continues
    assert int(resumed[0]["learner_updates"]) > int(rows[at - 1]["learner_updates"])  # and the learner's
    result = json.loads((second / "result.json").read_text())
    this_run = result["env_steps"] - steps_at_checkpoint
    assert result["env_steps_per_s"] <= 1.5 * this_run / result["wall_s"], result  # this run's steps only
    assert Path(result["checkpoint"]).is_dir()


def test_an_error_mid_run_leaves_a_final_checkpoint_result_json_and_one_line(ray_local, tmp_path, monkeypatch, capsys):
    from algorithms.vtrace_ppo import vtrace_ppo

    real, calls = vtrace_ppo.VTracePPO.training_step, {"n": 0}

    def failing(self):
        calls["n"] += 1
        if calls["n"] > 5:
            raise vtrace_ppo.EnvFailingError("env 'CartPole-v1' failed 20 steps in a row")
        return real(self)

    monkeypatch.setattr(vtrace_ppo.VTracePPO, "training_step", failing)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        sys.exit(
            main(
                ["train", "--env", "CartPole-v1", "--stop-timesteps", "10000000", "--output", str(out), "--set", *TINY]
            )
        )
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 1 and len(err.splitlines()) == 1 and "EnvFailingError: env 'CartPole-v1'" in err, err
    result = json.loads((out / "result.json").read_text())
    assert result["stop_reason"] == "error" and result["error"].startswith("EnvFailingError")
    assert (out / "checkpoints" / "final" / "drover_experiment.json").is_file()


@pytest.mark.slow
def test_the_redis_password_is_written_nowhere(tmp_path, monkeypatch):
    """A run over Redis with the password in the URL: no file it writes (checkpoints with their pickles,
    result.json, progress.csv, TensorBoard events) and no Tune param space holds the password."""
    from app.experiment import Experiment
    from app.tune_search import _param_space
    from tests.redis_server import RedisServer

    monkeypatch.delenv("REDIS_PASSWORD", raising=False)
    with RedisServer() as server:
        out = tmp_path / "run"
        stdout = _run(
            ["train", "--env", "CartPole-v1", "--sample-queue", server.url, "--stop-timesteps", "3000"]
            + ["--output", str(out), "--checkpoint-every", "1", "--set", *TINY]
        )
        space, _ = _param_space(Experiment(env="CartPole-v1", sample_queue=server.url), [])
    secret = server.password.encode()
    files = [p for p in out.rglob("*") if p.is_file()]
    assert any(p.name.endswith(".pkl") for p in files) and (out / "result.json").is_file()
    assert [str(p) for p in files if secret in p.read_bytes()] == []
    assert server.password not in stdout and server.password not in repr(space)
    assert json.loads((out / "result.json").read_text())["config"]["sample_queue"].startswith("redis://127.0.0.1:")


def test_the_eta_of_a_resumed_run_counts_only_the_steps_it_has_run():
    from dataclasses import fields

    from app.metrics import IterationMetrics
    from app.train import StopConditions

    values = {f.name: 0.0 for f in fields(IterationMetrics)}
    values.update(iteration=1100, env_steps=1_100_000, wall_s=100.0)  # resumed at 1M: 100k steps in 100 s
    m = IterationMetrics(**values)
    stop = StopConditions(timesteps=2_000_000)
    assert stop.eta_s(m, start_steps=1_000_000) == pytest.approx(900.0)
    assert stop.eta_s(m) == pytest.approx(900_000 * 100 / 1_100_000)  # a fresh run's own rate
    assert math.isnan(stop.eta_s(m, start_steps=1_100_000))  # no step run yet
