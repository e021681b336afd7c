"""drover CLI: one-line errors with exit code 2 before Ray starts; a real short training run."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.cli import main
from app.experiment import UsageError, parse_overrides

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    "argv,message",
    [
        (["train", "--env", "Spyder-v0"], "--env 'Spyder-v0': not a registered gymnasium id (closest: Spider-v0"),
        (["train", "--env", "nopkg.envs:Robot"], "--env 'nopkg.envs:Robot': cannot import 'nopkg.envs'"),
        (["train", "--env", "CartPole-v1", "--env-module", "nopkg"], "--env-module 'nopkg': cannot import it"),
        (["train", "--env", "Hopper-v5", "--preset", "fast"], "--preset 'fast' for Hopper-v5: it has no presets"),
        (["train", "--env", "CartPole-v1", "--config", "/nonexistent.yaml"], "--config '/nonexistent.yaml'"),
        (["train", "--env", "MountainCar-v0", "--set", "env.gravity=1"], "--env 'MountainCar-v0'"),
        (
            ["train", "--env", "CartPole-v1", "--preset", "fast"],
            "--preset 'fast' for CartPole-v1; allowed values: default",
        ),
        (["train", "--env", "CartPole-v1", "--set", "lr=-1"], "lr = -1; allowed values"),
        (["train", "--env", "CartPole-v1", "--set", "lrr=1"], "unknown training setting 'lrr'"),
        (["train", "--env", "Spider-v0", "--set", "env.foo=1"], "unknown env_config key 'foo'"),
        (["train", "--env", "Spider-v0", "--set", "model.activation=gelu"], "activation 'gelu'"),
        (["train", "--env", "Spider-v0", "--set", "nokey"], "expected key=value"),
        (["train", "--env", "Spider-v0", "--num-env-runners", "0"], "--num-env-runners '0'"),
        (
            ["train", "--env", "Spider-v0", "--resume", "/nonexistent"],
            "--resume '/nonexistent': not an RLlib checkpoint",
        ),
        (["train", "--env", "Spider-v0", "--placement", "gpu"], "argument --placement: invalid choice: 'gpu'"),
        (["train", "--env", "Spider-v0", "--set", "learners.num_gpu=1"], "--set learners.*: 'num_gpu'"),
        (["tune", "--env", "CartPole-v1", "--scheduler", "hyperband"], "argument --scheduler: invalid choice"),
        (["tune", "--env", "CartPole-v1", "--search", "lr=normal:0:1"], "DIST one of loguniform"),
        (["tune", "--env", "CartPole-v1", "--search", "lr=uniform:0.1:2"], "--search lr: 2.0 fails"),
        (["tune", "--env", "CartPole-v1", "--scheduler", "pbt"], "pbt needs at least one --search"),
        (["tune", "--env", "CartPole-v1", "--perturbation-interval", "500"], "is for --scheduler pbt, not 'asha'"),
        (["tune", "--env", "CartPole-v1", "--perturbation-interval", "0"], "--perturbation-interval '0'"),
        (["tune", "--env", "CartPole-v1", "--output", "/nonexistent", "--resume"], "--resume: no Tune experiment"),
        (["train", "--env", "CartPole-v1", "--stop-timesteps", "10", "--output", "/dev/null"], "is a file"),
        (["train", "--env", "CartPole-v1", "--stop-timesteps", "10", "--output", "/proc/drover"], "not writable"),
        (["train", "--env", "CartPole-v1", "--keep-checkpoints", "0"], "--keep-checkpoints '0'"),
        (["train", "--env", "CartPole-v1", "--stop-return", "nan"], "--stop-return 'nan'"),
        (["train", "--env", "CartPole-v1", "--stop-timesteps", "nan"], "--stop-timesteps 'nan'"),
        (["train", "--env", "CartPole-v1", "--stop-time-s", "inf"], "--stop-time-s 'inf'"),
        (["train", "--env", "CartPole-v1", "--num-env-runners", "100000"], "--num-env-runners '100000'"),
        (["train", "--env", "CartPole-v1", "--num-envs-per-runner", "100000"], "--num-envs-per-runner '100000'"),
        (["train", "--env", "CartPole-v1", "--num-learners", "1000"], "--num-learners '1000'"),
        (["train", "--env", "CartPole-v1", "--set", "model.actor_hiddens=[100000000]"], "actor_hiddens = [100000000]"),
        (["train", "--env", "CartPole-v1", "--set", "model.critic_hiddens=[]"], "critic_hiddens = []"),
        (["train", "--env", "CartPole-v1", "--set", "learners.num_gpus_per_learner=1"], "has no GPU"),
        (
            ["train", "--env", "CartPole-v1", "--set", "env_runners.rollout_fragment_length=0"],
            "rollout_fragment_length",
        ),
        (["train", "--env", "CartPole-v1", "--set", "grad_clip=0"], "grad_clip = 0; allowed values"),
        (["train", "--env", "CartPole-v1", "--set", "num_epochs=0"], "num_epochs = 0; allowed values"),
        (["train", "--env", "CartPole-v1", "--set", "clip_param=-1"], "clip_param = -1; allowed values"),
        (["train", "--env", "CartPole-v1", "--sample-queue", "redis://:pw@127.0.0.1:99999/0"], "port 99999"),
        (["train", "--env", "CartPole-v1", "--sample-queue", "ftp://x"], "allowed values: 'ray' or redis[s]://"),
        (["train", "--env", "CartPole-v1", "--sample-queue", "redis://127.0.0.1:6379/0"], "a password is required"),
        (["train", "--env", "Driving-v0", "--set", "env.duration_s=-1"], "'duration_s' = -1 is out of range"),
        (["train", "--env", "Driving-v0", "--set", "env.lanes_count=0"], "'lanes_count' = 0 is out of range"),
        (["train", "--env", "Spider-v0", "--set", "env.healthy_z_range=[1.0,0.1]"], "'healthy_z_range' = [1.0, 0.1]"),
        (["train", "--env", "Spider-v0", "--set", "env.frame_skip=0"], "'frame_skip' = 0 is out of range"),
        (["serve", "--checkpoint", "/nonexistent.onnx", "--port", "70000"], "--port '70000'"),
        (["serve", "--checkpoint", "/nonexistent.onnx", "--max-batch-size", "0"], "--max-batch-size '0'"),
        (["export", "--checkpoint", "/tmp", "--format", "pt", "--out", "x"], "argument --format: invalid choice"),
        (["evaluate", "--checkpoint", "/nonexistent"], "--checkpoint '/nonexistent': not an RLlib checkpoint"),
        (["evaluate", "--checkpoint", "/tmp", "--video", "a.avi"], "--video 'a.avi': allowed suffixes: .mp4, .gif"),
        (["evaluate", "--checkpoint", "/tmp", "--episodes", "0"], "--episodes '0'"),
        (["evaluate", "--policy", "idm", "--set", "lr=1"], "section 'training' does not apply to evaluate"),
        (["evaluate", "--policy", "idm", "--set", "env.lanes_count=9"], "'lanes_count' = 9 is out of range"),
        (["evaluate", "--policy", "sumo"], "expected a FILE.onnx (drover export) or idm"),
        (["evaluate", "--policy", "idm", "--seed", "-1"], "--seed '-1'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2_before_ray(argv, message, capsys, monkeypatch):
    import app.train

    monkeypatch.delenv("REDIS_PASSWORD", raising=False)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray was started for bad input")

    monkeypatch.setattr(app.train, "init_ray", no_ray)
    with pytest.raises(SystemExit) as exc:
        sys.exit(main(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_parse_overrides_sections():
    assert parse_overrides(["lr=1e-4", "env.friction=[0.5, 1.0]", "model.activation=tanh"]) == {
        "training": {"lr": 1e-4},
        "env": {"friction": [0.5, 1.0]},
        "model": {"activation": "tanh"},
    }
    with pytest.raises(UsageError, match="prefix 'foo'"):
        parse_overrides(["foo.bar=1"])


@pytest.mark.parametrize("command", ["train", "tune", "evaluate"])
def test_help_has_examples(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert f"examples:\n  drover {command}" in capsys.readouterr().out


def _drover(args: list[str], extra_env: dict[str, str] | None = None, **kwargs) -> subprocess.Popen:
    """``python -m app ARGS`` in its own process group (so that a test can kill all of it), no RAY_ADDRESS."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **(extra_env or {})}
    env.pop("RAY_ADDRESS", None)
    return subprocess.Popen(
        [sys.executable, "-m", "app", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        **kwargs,
    )


@pytest.mark.slow
def test_short_training_run_writes_results(tmp_path):
    out = tmp_path / "run"
    proc = _drover(
        [
            "train",
            "--env",
            "CartPole-v1",
            "--stop-timesteps",
            "40000",
            "--output",
            str(out),
            "--checkpoint-every",
            "1",
            "--keep-checkpoints",
            "1",
            "--set",
            "model.actor_hiddens=[16]",
            "model.critic_hiddens=[16]",
        ]
    )
    try:
        stdout, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stdout[-3000:]
    assert "iter 1 |" in stdout and "steps/s" in stdout and "return" in stdout
    result = json.loads((out / "result.json").read_text())
    for key in (
        "env_steps",
        "episode_return_mean",
        "best_episode_return_mean",
        "wall_s",
        "env_steps_per_s",
        "checkpoint",
        "config",
    ):
        assert key in result, key
    assert result["env_steps"] >= 8000 and Path(result["checkpoint"]).is_dir()
    # one checkpoint per iteration but the last (final instead); the newest and the best-return one kept
    periodic = sorted(p.name for p in (out / "checkpoints").iterdir() if p.name.startswith("iter_"))
    assert result["iterations"] >= 4 and 1 <= len(periodic) <= 2, (result["iterations"], periodic)
    assert f"iter_{result['iterations'] - 1:06d}" in periodic
    assert set(periodic) <= {f"iter_{result['iterations'] - 1:06d}", Path(result["best_checkpoint"]).name}
    assert Path(result["best_checkpoint"]).is_dir() and (out / "checkpoints" / "final").is_dir()
    rows = list(csv.DictReader(open(out / "progress.csv")))
    assert len(rows) == result["iterations"] and int(rows[-1]["env_steps"]) == result["env_steps"]
    # every sampled step trained on at most once in the count, whatever the passes and minibatches
    assert 0 < int(rows[-1]["trained_steps"]) <= result["env_steps"], rows[-1]["trained_steps"]
    assert (out / "learning_curve.png").stat().st_size > 1000
    assert any((out / "tensorboard").iterdir())


@pytest.mark.slow
def test_sigterm_saves_a_final_checkpoint_and_exits_cleanly(tmp_path):
    out = tmp_path / "run"
    proc = _drover(
        [
            "train",
            "--env",
            "CartPole-v1",
            "--stop-time-s",
            "600",
            "--output",
            str(out),
            "--checkpoint-every",
            "0",
            "--set",
            "model.actor_hiddens=[16]",
            "model.critic_hiddens=[16]",
        ]
    )
    try:
        deadline = time.time() + 180
        lines = []
        while time.time() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if line.startswith("iter 3 |"):
                break
        signalled = time.time()
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, "".join(lines)[-2000:] + rest[-2000:]
    result = json.loads((out / "result.json").read_text())
    assert result["stop_reason"] == "SIGTERM"
    assert Path(result["checkpoint"]).name == "final" and Path(result["checkpoint"]).is_dir()
    # written well within `ray job stop`'s grace before SIGKILL (3 s by default; the job runtime env sets 30)
    saved = (Path(result["checkpoint"]) / "drover_experiment.json").stat().st_mtime
    print(f"final checkpoint {saved - signalled:.2f} s after SIGTERM")
    assert saved - signalled < 3.0, saved - signalled


def test_settings_resolve_in_layers_and_print(tmp_path, capsys, monkeypatch):
    """Hopper-v5 has no preset: its space kind's defaults → --config FILE.yaml → --set; --print-config
    prints them and starts nothing."""
    import app.train

    monkeypatch.setattr(app.train, "init_ray", lambda *a, **k: (_ for _ in ()).throw(AssertionError("Ray started")))
    layer = tmp_path / "hopper.yaml"
    layer.write_text("training:\n  lr: 0.0001\n  gamma: 0.98\nenv_runners:\n  num_envs_per_env_runner: 4\n")
    argv = ["train", "--env", "Hopper-v5", "--config", str(layer), "--set", "gamma=0.97", "--print-config"]
    assert main([*argv, "--set", "lambda_=0.9"]) == 0  # a repeated --set adds to the first
    config = json.loads(capsys.readouterr().out)
    assert config["training"]["lr"] == 0.0001  # the file over the default (3e-4)
    assert config["training"]["gamma"] == 0.97  # --set over the file
    assert config["training"]["lambda_"] == 0.9
    assert config["env_runners"]["num_envs_per_env_runner"] == 4
    assert config["training"]["normalize_observations"] is True  # the continuous-control defaults
    assert config["training"]["shuffle_batch_per_epoch"] is True and config["training"]["kl_target"] == 0.05
    layer.write_text("trainin:\n  lr: 1\n")
    assert main(["train", "--env", "Hopper-v5", "--config", str(layer), "--print-config"]) == 2
    assert "unknown key 'trainin'" in capsys.readouterr().err


@pytest.mark.slow
def test_a_second_signal_stops_at_once_with_one_line(tmp_path):
    proc = _drover(["train", "--env", "CartPole-v1", "--stop-time-s", "600", "--output", str(tmp_path / "run")])
    try:
        deadline = time.time() + 180
        while time.time() < deadline and not proc.stdout.readline().startswith("iter 2 |"):
            pass
        proc.send_signal(signal.SIGINT)
        time.sleep(0.3)  # two signals at once can arrive as one
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 1 and "Traceback" not in rest, rest[-3000:]
    assert "second signal (SIGINT): stopped without a final checkpoint" in rest


@pytest.mark.parametrize("command", ["evaluate", "export"])
def test_a_corrupt_checkpoint_is_one_line(tmp_path, capsys, command):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "rllib_checkpoint.json").write_text("{}")
    (ckpt / "drover_experiment.json").write_text("{not json")
    extra = ["--out", str(tmp_path / "p.onnx")] if command == "export" else []
    assert main([command, "--checkpoint", str(ckpt), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert "unreadable drover_experiment.json" in err and len(err.splitlines()) == 1, err
    (ckpt / "drover_experiment.json").write_text(json.dumps({"env": "CartPole-v1", "env_config": {}}))
    assert main([command, "--checkpoint", str(ckpt), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "cannot be loaded" in err[-1] and len([e for e in err if e.startswith("drover: error")]) == 1, err
