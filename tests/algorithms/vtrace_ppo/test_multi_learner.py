"""Two CPU learners (torch DDP over gloo) consume different data, keep identical weights, and learn."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.experiment import Experiment
from app.metrics import MetricsTracker

pytestmark = pytest.mark.slow

# Measured on the 2-core machine (seed 0, CartPole preset, 2 learners × 512-step batches): the 1-learner
# test's threshold. Two CPU learners are the bottleneck here, and since the env runner got faster
# (batched connectors) it samples more than they train: RLlib's LearnerGroup drops ~30 % of the batches
# (`learner_group._ts_dropped`), so the budget in sampled steps is larger. Before that change: 500 after
# 278k sampled steps and 474 after 240k (424–472 updates); after it: 500 at 319k and 384k (430–480
# updates), best 340 / 373 after 400k, 425 after 651k (832 updates). Async CartPole runs vary ~2× in
# updates to the threshold; the budget is 1.5× the longest run seen (~5 min at most).
THRESHOLD, BUDGET = 450.0, 1_000_000


def _weights(algo) -> list[dict[str, np.ndarray]]:
    results = algo.learner_group.foreach_learner(
        lambda learner: {
            k: v.detach().cpu().numpy().copy() for k, v in learner.module["default_policy"].state_dict().items()
        }
    )
    return [r.get() for r in results]


def test_two_learners_stay_identical_and_learn_cartpole(ray_local):
    algo = Experiment(env="CartPole-v1", seed=0, num_learners=2).build_config().build_algo()
    best, steps, checks = -math.inf, 0, 0
    try:
        while steps < BUDGET and best < THRESHOLD:
            result = algo.train()
            steps = result["env_runners"].get("num_env_steps_sampled_lifetime", 0) or 0
            best = max(best, result["env_runners"].get("episode_return_mean", -math.inf) or -math.inf)
            if result["training_iteration"] % 5 == 0:  # a run that reached 450 early was checked once
                a, b = _weights(algo)
                assert a.keys() == b.keys()
                differ = [k for k in a if not np.array_equal(a[k], b[k])]
                assert not differ, f"learners diverged at iteration {result['training_iteration']}: {differ}"
                checks += 1
        updates = result["learners"]["__all_modules__"]["num_learner_updates"]
        # The batches RLlib's LearnerGroup dropped for busy learners are reported and in dropped_steps.
        group_dropped = result["learner_group"]["num_env_steps_dropped"]
        assert 0 <= group_dropped <= algo.learner_group.get_stats()["learner_group_ts_dropped_lifetime"]
        assert MetricsTracker().update(result, wall_s=1.0).dropped_steps >= group_dropped
        a, b = _weights(algo)
        assert all(np.array_equal(a[k], b[k]) for k in a)
        checks += 1
    finally:
        algo.stop()
    assert checks >= 3 and updates >= 20
    assert best >= THRESHOLD, f"best mean return {best:.1f} after {steps} steps"
