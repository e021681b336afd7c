"""MetricsTracker: the figures read out of an RLlib result dict."""

from __future__ import annotations

import math

from app.metrics import MODULE, MetricsTracker, dropped_steps


def _result(**learner_group) -> dict:
    return {
        "training_iteration": 3,
        "env_runners": {"num_env_steps_sampled_lifetime": 4096, "episode_return_mean": 12.5},
        "learners": {
            "__all_modules__": {
                "num_learner_updates": 4,
                "num_env_steps_dropped_queue": 512.0,
                "num_env_steps_trained_distinct": 3000.0,
                "num_env_steps_trained_lifetime": 96_000.0,  # RLlib's: the batch again at every minibatch
            },
            MODULE: {
                "num_env_steps_dropped_stale": 64.0,
                "policy_lag_mean": 1.5,
                "mean_kl": 0.02,
                "kl_coeff": 0.3,
                "gradients_default_optimizer_global_norm": 7.5,
                "explained_variance": 0.75,
            },
        },
        "learner_group": learner_group,
        "sample_queue": {"num_env_steps_dropped": 32.0},
    }


def test_dropped_steps_count_every_place_that_drops():
    m = MetricsTracker().update(_result(num_env_steps_dropped=1024.0), wall_s=2.0)
    assert m.dropped_steps == dropped_steps(_result(num_env_steps_dropped=1024.0)) == 512 + 64 + 1024 + 32
    assert (m.env_steps, m.env_steps_per_s, m.policy_lag_mean, m.trained_steps) == (4096, 2048.0, 1.5, 3000)
    assert (m.mean_kl, m.explained_variance, m.kl_coeff, m.grad_global_norm) == (0.02, 0.75, 0.3, 7.5)


def test_missing_sources_count_as_zero():
    result = _result()
    del result["sample_queue"], result["learner_group"]
    m = MetricsTracker().update(result, wall_s=1.0)
    assert m.dropped_steps == 512 + 64 and m.episode_return_mean == 12.5 and math.isnan(m.entropy)


def test_the_last_100_episodes_span_iterations_weighted_by_their_episode_counts():
    tracker = MetricsTracker()
    for ret, episodes in ((10.0, 60), (20.0, 30), (40.0, 30)):
        result = _result()
        result["env_runners"].update(episode_return_mean=ret, num_episodes=episodes)
        m = tracker.update(result, wall_s=1.0)
    # the newest 30 + 30 episodes whole, then 40 of the oldest iteration's 60
    assert math.isclose(m.episode_return_mean_last_100, (40 * 10 + 30 * 20 + 30 * 40) / 100)
    assert m.episode_return_mean == 40.0  # RLlib's figure: this iteration's episodes only
    result = _result()
    result["env_runners"].update(episode_return_mean=float("nan"), num_episodes=0)
    assert tracker.update(result, wall_s=2.0).episode_return_mean_last_100 == m.episode_return_mean_last_100


def test_recent_returns_drop_what_falls_out_of_the_window():
    from app.metrics import RecentReturns

    recent = RecentReturns(n=10)
    assert math.isnan(recent.mean())
    recent.add(100.0, 50)
    recent.add(1.0, 10)  # ten newer episodes fill the window
    assert recent.mean() == 1.0 and len(recent._iterations) == 1
    recent.add(3.0, 0)  # a count RLlib did not report: one episode
    assert math.isclose(recent.mean(), (9 * 1.0 + 3.0) / 10)
