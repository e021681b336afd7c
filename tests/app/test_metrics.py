"""MetricsTracker: the figures read out of an RLlib result dict."""

from __future__ import annotations

import math

from app.metrics import MODULE, MetricsTracker


def _result(**learner_group) -> dict:
    return {
        "training_iteration": 3,
        "env_runners": {"num_env_steps_sampled_lifetime": 4096, "episode_return_mean": 12.5},
        "learners": {
            "__all_modules__": {"num_learner_updates": 4, "num_env_steps_dropped_queue": 512.0},
            MODULE: {"num_env_steps_dropped_stale": 64.0, "policy_lag_mean": 1.5},
        },
        "learner_group": learner_group,
        "sample_queue": {"num_env_steps_dropped": 32.0},
    }


def test_dropped_steps_count_every_place_that_drops():
    m = MetricsTracker().update(_result(num_env_steps_dropped=1024.0), wall_s=2.0)
    assert m.dropped_steps == 512 + 64 + 1024 + 32
    assert (m.env_steps, m.env_steps_per_s, m.policy_lag_mean) == (4096, 2048.0, 1.5)


def test_missing_sources_count_as_zero():
    result = _result()
    del result["sample_queue"], result["learner_group"]
    m = MetricsTracker().update(result, wall_s=1.0)
    assert m.dropped_steps == 512 + 64 and m.episode_return_mean == 12.5 and math.isnan(m.entropy)
