"""Learning runs with real thresholds (the presets in app/presets.py; each run a few minutes).

A run stops as soon as the mean episode return reaches the threshold, or fails when the step budget
is spent first. The Spider-v0 and Driving-v0 thresholds are the measured rise over a short run (see the tests).
"""

from __future__ import annotations

import math

import pytest

from app.experiment import Experiment

pytestmark = pytest.mark.slow


def run(env_name: str, threshold: float, max_steps: int, overrides=None) -> tuple[float, int, float]:
    """Train until the mean return reaches ``threshold``; returns (best return, steps, first return)."""
    config = Experiment(env=env_name, seed=0, overrides=overrides or {}).build_config()
    algo = config.build_algo()
    best, first, steps = -math.inf, math.nan, 0
    try:
        while steps < max_steps:
            result = algo.train()
            steps = result["env_runners"].get("num_env_steps_sampled_lifetime", 0) or 0
            ret = result["env_runners"].get("episode_return_mean", math.nan)
            if not math.isnan(ret):
                first = ret if math.isnan(first) else first
                best = max(best, ret)
            if best >= threshold:
                break
    finally:
        algo.stop()
    print(f"{env_name}: first {first:.1f}, best {best:.1f} after {steps} env steps")
    return best, steps, first


# Where the preset's runs first reach 450: docs/benchmarks.md#cartpole-holding-the-return; the budget
# leaves room above the slowest of them.
def test_cartpole_reaches_450_within_400k_steps(ray_local):
    best, steps, _ = run("CartPole-v1", 450.0, 400_000)
    assert best >= 450.0, f"best mean return {best:.1f} after {steps} steps"


def test_pendulum_reaches_minus_400_within_500k_steps(ray_local):
    best, steps, _ = run("Pendulum-v1", -400.0, 500_000)
    assert best >= -400.0, f"best mean return {best:.1f} after {steps} steps"


# Measured on the 2-core machine with the preset (50 Hz control, 32 envs per runner) and 500-step (10 s)
# episodes, seed 0: first reported mean return 474 (standing: the healthy bonus is at most 1 per step and
# the other terms are costs, except ẋ), 500–620 up to 290k env steps, then above 640 (forward progress,
# ≥ 0.28 m/s on average over an episode) at 291k, 309k and 322k in three runs and not yet at 332k in a
# fourth (the samplers run asynchronously, so runs differ); 640–960 from 400k on. The budget leaves
# room for the slowest of those runs.
SPIDER_THRESHOLD, SPIDER_BUDGET = 640.0, 500_000


def test_spider_return_rises(ray_local):
    """Spider-v0 with 500-step episodes: the mean return rises from ~474 above the measured 640."""
    best, steps, first = run("Spider-v0", SPIDER_THRESHOLD, SPIDER_BUDGET, {"env": {"max_episode_steps": 500}})
    assert best >= SPIDER_THRESHOLD, f"best {best:.1f} (first {first:.1f}) after {steps} steps"


# Easy roads (2 lanes, light traffic, no stalled cars or pedestrians, 20 s episodes) with the Driving-v0
# preset and its safe-distance reward: a random policy's episode return is −228 on average (sd 79, best −59
# in 60 episodes; it crashes or leaves the road after 90 of 200 steps); the mean return first passed −100
# (whole episodes driven) after 29k and 26k env steps with seeds 0 and 1 on the preset before kickstarting,
# and after 10k and 14k on the preset now (the IDM/MOBIL teacher, the braking and crossing demands),
# under a minute each on 2 cores.
DRIVING_EASY = {"lanes_count": 2, "traffic_density": 0.3, "stalled_vehicles": 0, "pedestrians": 0, "duration_s": 20.0}
DRIVING_THRESHOLD, DRIVING_BUDGET = -100.0, 100_000


def test_driving_return_rises_above_random_driving(ray_local):
    """Driving-v0 on easy roads: the mean return rises from a random policy's −228 above −100."""
    best, steps, first = run("Driving-v0", DRIVING_THRESHOLD, DRIVING_BUDGET, {"env": DRIVING_EASY})
    assert best >= DRIVING_THRESHOLD, f"best {best:.1f} (first {first:.1f}) after {steps} steps"


# Kickstarting on Driving-v0's default roads with the IDM/MOBIL teacher, λ_KS = 10 (seed 0, 2 runners):
# the kickstarting loss ‖m_θ − ā_T‖² was 3.3 on the first update and 0.83 by 21k env steps, 0.3–1.3 after
# (the labels of a student's states are noisier than the teacher's own). The mean of three consecutive
# updates' losses below 1.5 within 40k env steps is the measured fall with room for the run-to-run spread.
KICKSTART_THRESHOLD, KICKSTART_BUDGET = 1.5, 40_000


def test_kickstarting_pulls_the_policy_toward_the_teachers_actions(ray_local):
    overrides = {"env": {"teacher": "idm"}, "training": {"kickstart_coeff": 10.0}}
    config = Experiment(env="Driving-v0", seed=0, overrides=overrides).build_config()
    algo = config.build_algo()
    losses, steps = [], 0
    try:
        while steps < KICKSTART_BUDGET and not (len(losses) >= 3 and sum(losses[-3:]) / 3 < KICKSTART_THRESHOLD):
            result = algo.train()
            steps = result["env_runners"].get("num_env_steps_sampled_lifetime", 0) or 0
            loss = result.get("learners", {}).get("default_policy", {}).get("kickstart_loss")
            if loss is not None and math.isfinite(loss):
                losses.append(float(loss))
    finally:
        algo.stop()
    print(f"kickstart_loss: first {losses[:1]}, last {losses[-1:]} after {steps} env steps")
    assert losses and losses[0] > 2.0, losses[:3]  # the untrained policy is far from the teacher
    assert sum(losses[-3:]) / 3 < KICKSTART_THRESHOLD, f"{losses[-5:]} after {steps} env steps"
