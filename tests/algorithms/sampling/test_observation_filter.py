"""BatchMeanStdFilter equals RLlib's sequential MeanStdFilter: same statistics, same normalised obs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from ray.rllib.connectors.env_to_module import MeanStdFilter
from ray.rllib.env.single_agent_episode import SingleAgentEpisode
from ray.rllib.utils.filter import RunningStat

from algorithms.sampling.observation_filter import BatchMeanStdFilter, push_batch


def test_push_batch_equals_sequential_pushes():
    rng = np.random.default_rng(0)
    seq, bat = RunningStat((5,)), RunningStat((5,))
    for m in (1, 7, 3, 16):
        x = rng.normal(3.0, 2.0, size=(m, 5))
        for row in x:
            seq.push(row)
        push_batch(bat, x)
        for name in ("mean_array", "sum_sq_diff_array", "mean_delta_array", "sum_sq_diff_delta_array"):
            np.testing.assert_allclose(getattr(bat, name), getattr(seq, name), rtol=1e-10, atol=1e-10)
        assert (bat.num_pushes, bat.num_pushes_delta) == (seq.num_pushes, seq.num_pushes_delta)
    np.testing.assert_allclose(bat.std, seq.std, rtol=1e-10)


def test_connector_matches_rllibs_filter_step_by_step():
    space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    rng = np.random.default_rng(1)
    ours, theirs = BatchMeanStdFilter(), MeanStdFilter()
    ours.input_observation_space = theirs.input_observation_space = space  # as a pipeline sets it
    obs = rng.normal(5.0, 3.0, size=(4, 3)).astype(np.float32)
    eps = {k: [SingleAgentEpisode(observations=[o.copy()], observation_space=space) for o in obs] for k in "ab"}
    for step in range(120):
        ours(rl_module=None, batch={}, episodes=eps["a"])
        theirs(rl_module=None, batch={}, episodes=eps["b"])
        rs_a, rs_b = ours._filters[None].running_stats, theirs._filters[None].running_stats
        np.testing.assert_allclose(rs_a.mean, rs_b.mean, rtol=1e-6)
        np.testing.assert_allclose(rs_a.std, rs_b.std, rtol=1e-6)
        if step >= 100:  # RLlib's filter normalises sub-env i with i more pushes: equal up to O(m / n)
            for a, b in zip(eps["a"], eps["b"], strict=True):
                np.testing.assert_allclose(a.get_observations(-1), b.get_observations(-1), atol=0.05)
        obs = rng.normal(5.0, 3.0, size=(4, 3)).astype(np.float32)
        for k in "ab":
            for e, o in zip(eps[k], obs, strict=True):
                e.add_env_step(o.copy(), 0, 0.0)
    state_a, state_b = ours.get_state(), theirs.get_state()
    assert state_a.keys() == state_b.keys()


def test_non_finite_rows_are_not_taken_in_and_normalise_to_finite_values():
    space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    rng = np.random.default_rng(2)
    poisoned, clean = BatchMeanStdFilter(), BatchMeanStdFilter()
    poisoned.input_observation_space = clean.input_observation_space = space
    good = rng.normal(1.0, 2.0, size=(50, 3)).astype(np.float32)
    bad = np.array([[np.nan, 0.0, 0.0], [np.inf, 1.0, 1.0]], dtype=np.float32)
    f_poisoned, f_clean = poisoned.agent_filters()[None], clean.agent_filters()[None]
    out = poisoned.normalize_batch(f_poisoned, np.concatenate([good[:25], bad, good[25:]]))
    clean.normalize_batch(f_clean, good)
    np.testing.assert_allclose(f_poisoned.running_stats.mean, f_clean.running_stats.mean, rtol=1e-6)
    np.testing.assert_allclose(f_poisoned.running_stats.std, f_clean.running_stats.std, rtol=1e-6)
    assert f_poisoned.running_stats.num_pushes == 50 and np.isfinite(out).all()
