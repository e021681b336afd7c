"""drover evaluate: per-env figures from info dicts, and real checkpoints of Spider-v0 and Driving-v0
evaluated with a video."""

from __future__ import annotations

import json
import math
from pathlib import Path

import imageio.v2 as imageio
import pytest

from app.cli import main
from app.evaluate import EpisodeStats, aggregate, evaluate
from app.experiment import Experiment
from app.train import save_checkpoint

TINY = {"actor_hiddens": [16], "critic_hiddens": [16]}


def test_spider_figures_from_infos():
    stats = EpisodeStats("Spider-v0", dt=0.02)
    stats.x0 = 1.0
    for x in (1.02, 1.04, 1.06, 1.08):  # 0.08 m in 4 steps of 0.02 s: 1 m/s
        stats.step(1.0, {"x_position": x})
    ep = stats.summary(terminated=True)
    assert ep["forward_speed"] == pytest.approx(1.0) and ep["fell"] and ep["return"] == 4.0
    report = aggregate("Spider-v0", [ep, {**ep, "forward_speed": 0.5, "fell": False}])
    assert report["forward_speed_mean"] == pytest.approx(0.75) and report["falls"] == 1


def test_driving_figures_from_infos():
    scenario = {"stalled_vehicles": 1, "pedestrians": 0, "friction": 0.9, "traffic_density": 0.5}
    stats = EpisodeStats("Driving-v0", dt=0.1, reset_info={"scenario": scenario})
    limit = {"speed_limit": 25.0}
    infos = [
        {"speed": 20.0, "speeding": False, "distance": 2.0, "lane": 0, "jerk": 3.0, "emergency_braking": True},
        {
            "speed": 30.0,
            "speeding": True,
            "distance": 5.0,
            "lane": 0,
            "jerk": 4.0,
            "side_guard": True,
        },  # starts speeding
        {"speed": 30.0, "speeding": True, "distance": 8.0, "lane": 1, "emergency_braking": True},  # not a new onset
        {
            "speed": 20.0,
            "emergency_braking": True,  # still braking: not a new onset
            "side_guard": True,  # steering again: a new onset
            "unsignalled_lane_change": True,
            "crashed": True,
            "hit": "car/rear",
            "distance": 10.0,
            "lane": 1,
        },
    ]
    for info in infos:
        stats.step(0.5, {**limit, **info})
    ep = stats.summary(terminated=True)
    assert ep["violations"] == 2 and ep["crashed"] and ep["mean_speed"] == pytest.approx(25.0)
    assert ep["speed_fraction"] == pytest.approx(1.0) and ep["lane_changes"] == 1
    assert ep["jerk_rms"] == pytest.approx(math.sqrt((9 + 16) / 4))
    assert ep["scenario_kinds"] == ["stalled cars"] and ep["emergency_brakings"] == 2 and ep["side_guard_steers"] == 2
    other = {**ep, "crashed": False, "violations": 0, "speeding_onsets": 0, "unsignalled_lane_changes": 0}
    report = aggregate("Driving-v0", [ep, {**other, "distance_m": 990.0, "scenario_kinds": ["none of these"]}])
    assert report["collision_rate"] == 0.5 and report["collisions_per_100km"] == pytest.approx(100.0)
    assert report["violations_per_km"] == pytest.approx(2 / 1.0)
    assert report["emergency_brakings_per_km"] == pytest.approx(4 / 1.0)
    assert report["side_guard_steers_per_km"] == pytest.approx(4 / 1.0)
    assert report["by_scenario"]["stalled cars"]["collision_rate"] == 1.0
    assert report["by_scenario"]["none of these"]["collision_rate"] == 0.0
    assert report["by_scenario"]["pedestrians"] == {"episodes": 0}
    assert report["collisions_by_hit"] == {"car/rear": 1}


def test_the_reference_driver_is_evaluated_without_a_checkpoint(tmp_path):
    """``--policy idm --env Driving-v0``: the same figures and a markdown table, the env changed with
    ``--set env.*``."""
    out = tmp_path / "idm.json"
    args = ["evaluate", "--policy", "idm", "--env", "Driving-v0", "--episodes", "2"]
    args += ["--set", "env.duration_s=3", "env.lanes_count=2"]
    assert main([*args, "--output", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["policy"] == "idm" and report["episodes"] == 2 and report["first_seed"] == 1_000_000
    assert report["env_config"] == {"duration_s": 3, "lanes_count": 2}
    assert all(e["length"] == 30 for e in report["per_episode"])  # 3 s at 10 Hz, no crash
    table = out.with_suffix(".md").read_text()
    assert "| idm | all | 2 |" in table and "speed ÷ limit" in table


def test_an_env_the_driver_does_not_drive_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "idm.json"
    assert main(["evaluate", "--policy", "idm", "--env", "CartPole-v1", "--output", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "drover: error: --env 'CartPole-v1': --policy idm drives 'Driving-v0' only", err
    assert not out.exists()


def _checkpoint(tmp_path, env: str, env_config: dict) -> str:
    experiment = Experiment(env=env, seed=0, overrides={"env": env_config, "model": TINY})
    algo = experiment.build_config().build_algo()
    try:
        algo.train()
        return save_checkpoint(algo, experiment, tmp_path / "checkpoints" / "final")
    finally:
        algo.stop()


@pytest.mark.slow
@pytest.mark.parametrize(
    "env,env_config,video,keys",
    [
        ("Spider-v0", {"max_episode_steps": 40}, "spider.mp4", ("forward_speed_mean", "falls")),
        ("Driving-v0", {"duration_s": 2.0}, "drive.gif", ("collision_rate", "mean_speed", "violations_per_km")),
    ],
)
def test_evaluate_a_checkpoint_with_video(ray_local, tmp_path, env, env_config, video, keys):
    checkpoint = _checkpoint(tmp_path, env, env_config)
    report = evaluate(tmp_path / "checkpoints" / "final", episodes=2, deterministic=True, video=tmp_path / video)
    assert report["episodes"] == 2 and report["env"] == env and report["checkpoint"] == checkpoint
    for key in keys:
        assert key in report and not (isinstance(report[key], float) and math.isnan(report[key])), key
    frames = imageio.mimread(tmp_path / video, memtest=False)
    assert len(frames) >= 5 and frames[0].ndim == 3 and frames[0].std() > 0  # a real picture, not blank

    # The CLI: same checkpoint, report written as JSON.
    assert main(["evaluate", "--checkpoint", checkpoint, "--episodes", "1", "--output", str(tmp_path / "e.json")]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 1


def test_the_report_is_written_after_every_episode(ray_local, tmp_path, monkeypatch):
    """An evaluation stopped after its second episode leaves a report of two episodes, marked incomplete."""
    from app import evaluate as evaluate_module

    _checkpoint(tmp_path, "CartPole-v1", {})
    written = []
    real = evaluate_module.EpisodeStats.summary

    def summary(self, terminated):
        if len(written) == 2:
            raise KeyboardInterrupt  # stopped during the third episode
        written.append(1)
        return real(self, terminated)

    monkeypatch.setattr(evaluate_module.EpisodeStats, "summary", summary)
    out = tmp_path / "eval.json"
    with pytest.raises(KeyboardInterrupt):
        evaluate(tmp_path / "checkpoints" / "final", episodes=5, output=out)
    partial = json.loads(out.read_text())
    assert partial["episodes"] == 2 and partial["complete"] is False


def test_the_shipped_driving_model_drives_the_env_as_it_is(tmp_path):
    """models/driving-v0 (an exported policy, no checkpoint) still fits Driving-v0's spaces: an env change
    that alters the observation fails here, not in a user's hands."""
    model = Path(__file__).resolve().parents[2] / "models" / "driving-v0"
    out = tmp_path / "evaluation.json"
    assert main(["evaluate", "--checkpoint", str(model), "--episodes", "2", "--output", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["episodes"] == 2 and report["env"] == "Driving-v0" and report["km"] > 0
