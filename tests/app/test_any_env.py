"""drover train takes what users bring, with no preset: a module:Class from a package outside the project,
ids a module registers (--env-module), gymnasium's MuJoCo (Hopper-v5) and highway-env (highway-fast-v0);
the checkpoint's experiment file is enough for drover evaluate."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import textwrap
from pathlib import Path

import pytest

from tests.app.test_cli import _drover as drover
from tests.envs.test_user_envs import PACKAGE

ROOT = Path(__file__).resolve().parents[2]
TINY = ["model.actor_hiddens=[16]", "model.critic_hiddens=[16]"]


def _drover(args: list[str], pythonpath: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    proc = drover(args, {"PYTHONPATH": f"{pythonpath}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"})
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out)


@pytest.fixture(scope="module")
def outside_package(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("outside")
    (root / "robot_envs").mkdir()
    (root / "robot_envs" / "__init__.py").write_text(textwrap.dedent(PACKAGE))
    return root


@pytest.mark.slow
@pytest.mark.parametrize(
    "env_args,steps",
    [
        (["--env", "robot_envs:TargetEnv"], 3000),
        (["--env", "Hopper-v5"], 1000),
        (["--env", "highway-fast-v0", "--num-envs-per-runner", "2"], 200),
    ],
)
def test_train_then_evaluate_what_users_bring(outside_package, tmp_path, env_args, steps):
    out = tmp_path / "run"
    run = _drover(
        ["train", *env_args, "--stop-timesteps", str(steps), "--output", str(out), "--set", *TINY], outside_package
    )
    assert run.returncode == 0, run.stdout[-3000:]
    result = json.loads((out / "result.json").read_text())
    assert result["env_steps"] >= steps and result["config"]["preset"] == "default"
    evaluation = _drover(
        ["evaluate", "--checkpoint", str(out / "checkpoints" / "final"), "--episodes", "1"], outside_package
    )
    assert evaluation.returncode == 0, evaluation.stdout[-3000:]
    assert json.loads((out / "checkpoints" / "evaluation.json").read_text())["episodes"] == 1
