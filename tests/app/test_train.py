"""drover train --resume: refused for another env or settings before Ray starts; a resumed run carries on
at the return it had (the weights, the connector state and the step count come back)."""

from __future__ import annotations

import csv
import json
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


@pytest.mark.slow
def test_resume_carries_on_at_the_return_it_had_and_refuses_other_settings(tmp_path, capsys, monkeypatch):
    first = tmp_path / "first"
    _run(
        ["train", "--env", "CartPole-v1", "--seed", "0", "--stop-return", "150", "--stop-timesteps", "200000"]
        + ["--output", str(first), "--checkpoint-every", "1", "--keep-checkpoints", "1", "--set", *TINY]
    )
    rows = list(csv.DictReader(open(first / "progress.csv")))
    periodic = sorted((first / "checkpoints").glob("iter_*"))[-1]  # as if the run had been killed after it
    at_checkpoint = rows[int(periodic.name.split("_")[1]) - 1]
    before = float(at_checkpoint["episode_return_mean"])
    assert before > 100, rows[-1]

    # another env or other settings: one line, exit 2, nothing started
    import app.train

    monkeypatch.setattr(app.train, "init_ray", lambda *a, **k: (_ for _ in ()).throw(AssertionError("Ray started")))
    for argv, message in (
        (["--env", "Pendulum-v1"], "env = 'Pendulum-v1' here, 'CartPole-v1' in the checkpoint"),
        (["--env", "CartPole-v1", "--set", *TINY, "lr=0.1"], "training.lr = 0.1 here"),
        (["--env", "CartPole-v1", "--set", "model.actor_hiddens=[64]", "model.critic_hiddens=[32]"], "model.actor"),
    ):
        with pytest.raises(SystemExit) as exc:
            sys.exit(main(["train", *argv, "--resume", str(periodic), "--stop-timesteps", "10"]))
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2 and message in err and len(err.splitlines()) == 1, err
    monkeypatch.undo()

    second = tmp_path / "second"
    steps_at_checkpoint = int(at_checkpoint["env_steps"])
    _run(
        ["train", "--env", "CartPole-v1", "--seed", "0", "--resume", str(periodic), "--output", str(second)]
        + ["--stop-timesteps", str(steps_at_checkpoint + 6000), "--set", *TINY]
    )
    resumed = list(csv.DictReader(open(second / "progress.csv")))
    after = float(resumed[0]["episode_return_mean"])
    # within noise of the return at the checkpoint (a fresh policy returns ~22), not a restart from scratch
    assert after > 0.5 * before and after > 80, (before, [r["episode_return_mean"] for r in resumed])
    assert int(resumed[0]["env_steps"]) > steps_at_checkpoint  # the step count continues
    result = json.loads((second / "result.json").read_text())
    this_run = result["env_steps"] - steps_at_checkpoint
    assert result["env_steps_per_s"] <= 1.5 * this_run / result["wall_s"], result  # this run's steps only
    assert Path(result["checkpoint"]).is_dir()


def _latest_row(path: Path) -> dict | None:
    try:
        rows = list(csv.DictReader(open(path)))
    except OSError:
        return None
    return rows[-1] if rows else None


@pytest.mark.slow
def test_a_killed_env_runner_is_restarted_and_training_goes_on(tmp_path):
    """kill -9 of the only env runner: RLlib restarts the actor, it rebuilds its env and pulls the current
    weights and filter state, training continues, and the restart is reported (bench/drills.py: ten)."""
    import time

    import psutil

    out = tmp_path / "run"
    proc = _drover(
        ["train", "--env", "CartPole-v1", "--seed", "0", "--stop-timesteps", "80000", "--output", str(out)]
        + ["--set", *TINY, "normalize_observations=true"]
    )
    kills, returns_at_kill = 0, []
    try:
        deadline = time.time() + 400
        while kills < 1 and time.time() < deadline and proc.poll() is None:
            row = _latest_row(out / "progress.csv")
            if row and int(row["env_steps"]) > 20_000 * (kills + 1) and int(row["env_runner_restarts"]) == kills:
                runners = [
                    p
                    for p in psutil.Process(proc.pid).children(recursive=True)  # this run's own processes only
                    if any("VectorEnvRunner" in part for part in p.cmdline())
                ]
                assert len(runners) == 1, runners
                runners[0].kill()
                kills += 1
                returns_at_kill.append(float(row["episode_return_mean"]))
            time.sleep(0.5)
        stdout, _ = proc.communicate(timeout=400)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert kills == 1 and proc.returncode == 0, stdout[-3000:]
    result = json.loads((out / "result.json").read_text())
    assert result["env_runner_restarts"] >= 1 and result["env_steps"] >= 80_000
    assert "runner restarts" in stdout
    # no learner state lost: after the restart the policy plays at the level it had (CartPole's return
    # oscillates, so the mean over the iterations after the kill, not the last one), far above random (~22)
    after = [float(r["episode_return_mean"]) for r in csv.DictReader(open(out / "progress.csv"))][-10:]
    assert sum(after) / len(after) > max(50, 0.5 * returns_at_kill[0]), (returns_at_kill, after)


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
