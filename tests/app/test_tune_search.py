"""drover tune: search-term parsing, validation before Ray, a real ASHA search, and resuming an
interrupted search with Tune's restore."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.evaluate import evaluate
from app.experiment import Experiment, UsageError
from app.tune_search import SearchTerm, _scheduler, parse_search, validate_search

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--set", "model.actor_hiddens=[16]", "model.critic_hiddens=[16]"]


def test_parse_search_terms():
    terms = parse_search(["lr=loguniform:1e-4:1e-3", "entropy_coeff=choice:0,0.01", "env.frame_skip=randint:1:5"])
    assert terms[0] == SearchTerm("training", "lr", "loguniform", [1e-4, 1e-3])
    assert terms[1].args == [0, 0.01] and terms[1].candidates() == [0, 0.01]
    assert terms[2].section == "env" and terms[2].candidates() == [1, 4]


def test_grid_terms_take_json_arrays_of_values_with_commas():
    weights = [{"collision": 50, "headway": 0.5}, {"collision": 800}]
    (term,) = parse_search([f"env.reward_weights=grid:{json.dumps(weights)}"])
    assert term.dist == "grid" and term.candidates() == weights
    assert term.domain() == {"grid_search": weights}  # Tune runs every value
    validate_search(Experiment(env="Driving-v0"), [term])  # each weighting builds the env
    with pytest.raises(UsageError, match="--search env.reward_weights: .*colision"):
        validate_search(Experiment(env="Driving-v0"), parse_search(['env.reward_weights=grid:[{"colision": 1}]']))


@pytest.mark.parametrize(
    "items,message",
    [
        (["lr"], "expected key=DIST:ARGS"),
        (["lr=normal:0:1"], "DIST one of loguniform, uniform, randint, choice, grid"),
        (["lr=grid:[1e-4, 1e-3"], "not a JSON array"),
        (["lr=loguniform:0:1e-3"], "LOW > 0"),
        (["lr=uniform:1e-3:1e-4"], "LOW < HIGH"),
        (["foo.lr=uniform:0:1"], "prefix 'foo'"),
        (["lr=uniform:0.1:0.2", "lr=uniform:0.1:0.3"], "appears twice"),
    ],
)
def test_bad_search_terms(items, message):
    with pytest.raises(UsageError, match=message):
        parse_search(items)


def test_search_values_are_validated_at_their_bounds():
    experiment = Experiment(env="CartPole-v1")
    with pytest.raises(UsageError, match=r"--search clip_param: 20.0 fails: clip_param = 20.0"):
        validate_search(experiment, parse_search(["clip_param=uniform:0.1:20"]))
    with pytest.raises(UsageError, match="--search env.frame_skip"):
        validate_search(Experiment(env="Spider-v0"), parse_search(["env.frame_skip=choice:1,0"]))


def test_pbt_perturbs_every_eighth_of_the_budget_unless_told():
    mutations = {"lr": [1e-4, 1e-3]}
    assert _scheduler("pbt", 40_000, mutations, None)._perturbation_interval == 5_000
    assert _scheduler("pbt", 40_000, mutations, 7_000)._perturbation_interval == 7_000


def _tune(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("RAY_ADDRESS", None)
    return subprocess.Popen(
        [sys.executable, "-m", "app", "tune", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        errors="replace",  # an interrupted run can cut a multi-byte character of Tune's table
        start_new_session=True,
    )


def _finish(proc: subprocess.Popen, timeout: float) -> str:
    try:
        return proc.communicate(timeout=timeout)[0]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def _interrupt(proc: subprocess.Popen, grace: float) -> str:
    """A user's Ctrl-C (SIGINT to the process group), then SIGKILL if Tune is still stopping its trials after
    ``grace`` seconds: on a loaded machine it waits for a trial actor it was just starting (minutes)."""
    os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.communicate(timeout=grace)[0]
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate()[0]


@pytest.mark.slow
def test_search_is_interrupted_then_resumed_and_reports_the_best(tmp_path):
    out = tmp_path / "tune"
    args = [
        "--env",
        "CartPole-v1",
        "--num-samples",
        "3",
        "--search",
        "lr=loguniform:1e-4:1e-3",
        "--stop-timesteps",
        "3000",
        "--output",
        str(out),
        *TINY,
    ]
    proc = _tune(args)
    # Interrupt once the first trial has finished (Tune writes its result rows as it goes).
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        done = [p for p in out.glob("search/*/result.json") if '"done": true' in p.read_text()]
        if done:
            break
        time.sleep(1)
    first = _interrupt(proc, 30)
    assert (
        not (out / "best_config.json").exists() or len(json.loads((out / "best_config.json").read_text())["trials"]) < 3
    ), first[-2000:]

    resumed = _finish(_tune(args + ["--resume"]), 600)  # a guard against a hang, with room for a slow day
    summary = json.loads((out / "best_config.json").read_text())
    assert len(summary["trials"]) == 3 and all(t["error"] is None for t in summary["trials"]), resumed[-3000:]
    assert all(t["env_steps"] > 0 for t in summary["trials"])  # ASHA may stop weak trials before 3000
    best = max(t["best_episode_return_mean"] or -1 for t in summary["trials"])
    assert summary["best_episode_return_mean"] == best and 1e-4 <= summary["best_params"]["lr"] <= 1e-3
    assert "best_return" in resumed  # the results table
    assert all((Path(t["checkpoint"]) / "drover_experiment.json").is_file() for t in summary["trials"])
    report = evaluate(Path(summary["checkpoint"]), episodes=1)  # the best checkpoint can be evaluated
    assert report["env"] == "CartPole-v1" and report["episode_return_mean"] > 0


@pytest.mark.slow
def test_pbt_search_runs_and_perturbs(tmp_path):
    out = tmp_path / "pbt"
    args = [
        "--env",
        "CartPole-v1",
        "--scheduler",
        "pbt",
        "--num-samples",
        "2",
        "--max-concurrent",
        "2",
        "--search",
        "lr=loguniform:1e-4:1e-3",
        "--stop-timesteps",
        "40000",
        "--output",
        str(out),
        *TINY,
    ]
    # PBT exploits only while both trials run; with 8000 steps the faster env runner finished a trial in
    # ~6 iterations and one run in two had no perturbation; with 24000 one clean-clone CI run of three had
    # none either, so the trials are longer still.
    proc = _tune(args)
    log = _finish(proc, 400)
    assert proc.returncode == 0, log[-3000:]
    summary = json.loads((out / "best_config.json").read_text())
    assert len(summary["trials"]) == 2 and all(t["error"] is None for t in summary["trials"]), log[-3000:]
    assert "[Explore] Perturbed" in log  # PBT cloned a trial and changed its lr
