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


@pytest.mark.slow
@pytest.mark.parametrize(
    "env",
    [
        # uint8 H×W×C image, no preset, no --set: the image defaults put the Nature CNN before the MLP.
        "tests.envs.toy_envs:LitSideEnv",
        # MultiDiscrete observations and actions: one Categorical per component.
        "tests.envs.toy_envs:CopyDigitsEnv",
    ],
)
def test_image_and_multi_discrete_envs_learn_with_the_defaults(tmp_path, env):
    """Random play averages 0.5 (LitSide) and 0.25 (CopyDigits); 0.9 needs the pixels / every component."""
    out = tmp_path / "run"
    run = _drover(
        ["train", "--env", env, "--stop-return", "0.9", "--stop-timesteps", "40000", "--output", str(out)], ROOT
    )
    assert run.returncode == 0, run.stdout[-3000:]
    result = json.loads((out / "result.json").read_text())
    assert result["best_episode_return_mean"] >= 0.9, {k: result[k] for k in ("env_steps", "best_episode_return_mean")}
    if "LitSide" in env:  # the image layer of the defaults
        assert result["config"]["training"]["normalize_observations"] is False
        assert result["config"]["model"]["actor_hiddens"] == [256]
