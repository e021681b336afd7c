"""VTracePPO on a local Ray: data flow, policy lag, idle driver, observation filter restore, Tune, the
Redis queue's hand-off to local and remote learners."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest

from algorithms import VTracePPOConfig

SMALL = {"actor_hiddens": [32], "critic_hiddens": [32]}


def small_config(env="CartPole-v1", env_config=None, **training) -> VTracePPOConfig:
    return (
        VTracePPOConfig()
        .environment(env, env_config=env_config or {})
        .env_runners(num_env_runners=1, num_envs_per_env_runner=4, rollout_fragment_length=32)
        .training(train_batch_size_per_learner=256, **training)
        .rl_module(model_config=SMALL)
        .reporting(min_time_s_per_iteration=1)
    )


def train_until(algo, predicate, max_iters=40):
    result = {}
    for _ in range(max_iters):
        result = algo.train()
        if predicate(result):
            break
    return result


def learner(result):
    return result.get("learners", {}).get("default_policy", {})


TERMS = (
    "policy_loss",
    "vf_loss",
    "entropy",
    "mean_kl",
    "ppo_clip_fraction",
    "rho_mean",
    "rho_clip_fraction",
    "policy_lag_mean",
    "policy_lag_max",
    "value_mean",
    "value_std",
    "num_env_steps_dropped_stale",
)


def _finite(stats, key) -> float:
    value = stats[key]
    assert isinstance(value, (int, float, np.number)) and np.isfinite(value), f"{key} = {value!r}"
    return float(value)


def assert_meaningful_stats(stats, all_modules, config) -> None:
    """Every term reported, each a finite number in its range (CartPole: 2 discrete actions)."""
    missing = [key for key in TERMS if key not in stats]
    assert not missing, f"missing {missing} in {sorted(stats)}"
    value = {key: _finite(stats, key) for key in TERMS}
    assert value["vf_loss"] >= 0  # ½ E[(v - v_s)²]
    assert 0 <= value["entropy"] <= np.log(2) + 1e-6  # a categorical over 2 actions
    assert value["mean_kl"] >= -1e-6  # KL(behaviour ‖ current) of categoricals
    for fraction in ("ppo_clip_fraction", "rho_clip_fraction"):
        assert 0 <= value[fraction] <= 1, (fraction, value[fraction])
    assert value["rho_mean"] > 0  # a mean of exp(log-ratios)
    assert value["value_std"] > 0  # PopArt's σ
    assert value["policy_lag_max"] >= value["policy_lag_mean"] >= 0, (value["policy_lag_max"], value["policy_lag_mean"])
    assert value["num_env_steps_dropped_stale"] >= 0
    if config.max_policy_lag is None:  # no lag limit: nothing is too stale to train on
        assert value["num_env_steps_dropped_stale"] == 0

    # The queue's qsize() at each update; an iteration's result averages its updates (as it does the
    # policy lag, e.g. policy_lag_max 1.83 over 6 updates): a number in [0, learner_queue_size], not an int.
    depth = _finite(all_modules, "learner_queue_depth")
    assert 0 <= depth <= config.learner_queue_size, depth


def test_trains_and_reports_every_term(ray_local):
    algo = small_config().build_algo()
    try:
        result = train_until(algo, lambda r: "policy_loss" in learner(r))
        assert_meaningful_stats(learner(result), result["learners"]["__all_modules__"], algo.config)
    finally:
        algo.stop()


@pytest.mark.slow
def test_stale_steps_are_dropped_and_counted(ray_local):
    # Weights reach the runner only every 4 updates: most steps are more than 0 updates old.
    algo = small_config(max_policy_lag=0, broadcast_interval=4).build_algo()
    try:
        result = train_until(algo, lambda r: learner(r).get("num_env_steps_dropped_stale", 0) > 0)
        assert learner(result)["num_env_steps_dropped_stale"] > 0
        assert learner(result)["policy_lag_max"] > 0
    finally:
        algo.stop()


def test_driver_blocks_when_no_sample_is_ready(ray_local):
    import ray
    from ray.tune.registry import register_env

    from tests.algorithms.slow_env import SlowCartPole

    register_env("SlowCartPole", lambda cfg: SlowCartPole(cfg))
    config = small_config("SlowCartPole", {"delay_s": 0.004}).env_runners(num_envs_per_env_runner=1)
    algo = config.build_algo()
    try:
        algo.train()
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(3):
            algo.train()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        # The env runner produces ~250 steps/s; a driver spinning on ray.wait(timeout=0) burns ~100%.
        assert cpu / wall < 0.5, f"driver used {cpu / wall:.0%} of a core while waiting for samples"
    finally:
        algo.stop()
    del ray


@pytest.mark.slow
def test_runners_do_not_wait_for_a_slow_learner(ray_local, monkeypatch):
    """With the learner slowed to one 256-step update per 2 s the runners still sample at their own pace
    (thousands of steps/s): the learner's queue drops the oldest batches instead of the driver waiting
    for the learner thread (then sampling is paced by the learner: 3,357 steps in 15 iterations when
    measured with that wait)."""
    from algorithms.vtrace_ppo.learner import VTracePPOTorchLearner

    compute_loss = VTracePPOTorchLearner.compute_loss_for_module

    def slow_loss(self, **kwargs):
        time.sleep(0.5)
        return compute_loss(self, **kwargs)

    monkeypatch.setattr(VTracePPOTorchLearner, "compute_loss_for_module", slow_loss)
    algo = small_config(num_epochs=4, minibatch_size=256).build_algo()
    try:
        # Count 15 iterations from the first that received samples: the runner's start-up takes a few
        # iterations on an idle machine and more under load, and those iterations carry no runner metrics.
        sampled, sampling_iters, deadline = 0, 0, time.monotonic() + 180
        while sampled <= 4000 and sampling_iters < 15 and time.monotonic() < deadline:
            sampled = algo.train()["env_runners"].get("num_env_steps_sampled_lifetime", sampled)
            sampling_iters += sampled > 0
        queue = algo.learner_group._learner._learner_thread_in_queue  # the driver's own learner
        assert sampled > 4000, sampled
        assert queue.dropped_steps > 0
    finally:
        algo.stop()


def _updates(result) -> int:
    return result.get("learners", {}).get("__all_modules__", {}).get("num_learner_updates", 0)


def _filter_stats(state):
    (filt,) = (v for k, v in state["env_to_module_connector"].items() if "MeanStdFilter" in k)
    (agent,) = filt.values()
    return [(rs["num_pushes"], str(rs["mean_array"]), str(rs["sum_sq_diff_array"])) for rs in agent["running_stats"]]


def _remote_filter_stats(algo):
    states = algo.env_runner_group.foreach_env_runner(
        lambda r: r.get_state(components="env_to_module_connector"), local_env_runner=False
    )
    return [_filter_stats(s) for s in states]


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


@pytest.mark.slow
@pytest.mark.parametrize("into", ["new algorithm", "running algorithm"])
def test_observation_filter_is_restored_into_remote_runners(ray_local, tmp_path, into):
    from ray.rllib.algorithms.algorithm import Algorithm

    config = small_config(normalize_observations=True).env_runners(num_env_runners=2)
    algo = config.build_algo()
    try:
        train_until(algo, lambda r: r["env_runners"].get("num_env_steps_sampled_lifetime", 0) > 2000)
        checkpoint = algo.save_to_path(str(tmp_path / "ckpt"))
        expected = _filter_stats(algo.env_runner.get_state(components="env_to_module_connector"))
    finally:
        algo.stop()
    assert expected[0][0] > 1000  # the filter has seen the samples

    if into == "new algorithm":
        restored = Algorithm.from_checkpoint(checkpoint)
        # the runners' random state comes back too (a resume does not replay the run's first draws)
        import pickle
        from pathlib import Path

        from algorithms.vtrace_ppo.vtrace_ppo import RNG_STATE

        saved = pickle.loads((Path(checkpoint) / "algorithm_state.pkl").read_bytes())[RNG_STATE]["env_runners"]
        got = restored.env_runner_group.foreach_env_runner(
            lambda r: (r.worker_index, r.get_rng_state()), local_env_runner=False
        )
        assert sorted(saved) == [1, 2] and all(_same(state, saved[index]) for index, state in got)
    else:  # a live algorithm whose runners have statistics of their own
        restored = config.build_algo()
        train_until(restored, lambda r: r["env_runners"].get("num_env_steps_sampled_lifetime", 0) > 3000)
        for _ in range(3):  # while its learner thread trains (a restore under autograd used to kill it)
            restored.restore_from_path(checkpoint)
            restored.train()
        restored.restore_from_path(checkpoint)
    try:
        assert _remote_filter_stats(restored) == [expected, expected]
        server = restored._env_runner_state_server
        if server is not None:  # what runners pull next is the restored state, not the pre-restore one
            import ray

            assert _filter_stats(ray.get(server.pull.remote())) == expected
        before = _updates(restored.train())
        after = _updates(train_until(restored, lambda r: _updates(r) > before, max_iters=20))
        assert after > before  # and training goes on from it
        assert restored.learner_group._learner._learner_thread.is_alive()
    finally:
        restored.stop()


@pytest.mark.slow
def test_tune_runs_the_registered_trainable(ray_local, tmp_path):
    from ray import tune

    config = small_config()
    tuner = tune.Tuner(
        "VTracePPO",
        param_space=config,
        run_config=tune.RunConfig(stop={"training_iteration": 2}, storage_path=str(tmp_path), verbose=0),
    )
    results = tuner.fit()
    assert results.num_errors == 0
    assert results[0].metrics["training_iteration"] == 2


@pytest.mark.slow
@pytest.mark.parametrize("env_config", [{"discrete_controls": True}, {"camera": True, "camera_size": 16}])
def test_driving_dict_spaces_train(ray_local, env_config):
    """Dict observations and actions; with the camera, through a CNN in the learner and the runners."""
    import envs  # noqa: F401
    from algorithms.vtrace_ppo.encoders import observation_layout

    config = small_config("Driving-v0", env_config)
    layout = observation_layout(gym.make("Driving-v0", **env_config).observation_space, normalized=False)
    assert (layout is not None) == ("camera" in env_config)
    config.rl_module(model_config={**SMALL, "observation_layout": layout, "conv_filters": [[4, 4, 2], [8, 3, 1]]})
    algo = config.build_algo()

    def learner_weights() -> dict:  # copies: RLlib hands out numpy views of the learner's tensors
        return {k: np.array(v, copy=True) for k, v in algo.learner_group.get_weights()["default_policy"].items()}

    try:
        before = learner_weights()
        result = train_until(algo, lambda r: "policy_loss" in learner(r))
        assert np.isfinite(learner(result)["policy_loss"])
        if layout is not None:
            assert len(algo.get_module().actor[0].convs) == 1  # the camera; ego and lidar are vectors
            after = learner_weights()
            for net in ("actor", "critic"):  # the learner trained both CNNs
                key = f"{net}.0.convs.0.net.0.weight"
                assert not np.allclose(before[key], after[key]), key
    finally:
        algo.stop()


@pytest.mark.slow
def test_minibatches_of_whole_rows_train(ray_local):
    algo = small_config(minibatch_size=64, num_epochs=2).build_algo()
    try:
        result = train_until(algo, lambda r: "policy_loss" in learner(r))
        assert np.isfinite(learner(result)["policy_loss"]) and np.isfinite(learner(result)["vf_loss"])
    finally:
        algo.stop()


def test_shuffled_single_step_minibatches_train(ray_local):
    """shuffle_batch_per_epoch: targets once per batch, minibatches of any size (not whole rows)."""
    algo = small_config(shuffle_batch_per_epoch=True, minibatch_size=50, num_epochs=3).build_algo()
    try:
        result = train_until(algo, lambda r: "policy_loss" in learner(r))
        stats = learner(result)
        assert np.isfinite(stats["policy_loss"]) and np.isfinite(stats["vf_loss"])
        assert -1.0 <= stats["explained_variance"] <= 1.0 and 0.0 < stats["rho_mean"] <= 2.0
    finally:
        algo.stop()


def test_a_learning_rate_schedule_trains_and_decays(ray_local):
    """``lr`` as RLlib's piecewise schedule: the optimizer steps (multi-tensor Adam takes a float lr) and
    the rate follows the env steps sampled down to the schedule's end."""
    key = "default_optimizer_learning_rate"
    algo = small_config(lr=[[0, 1e-3], [2000, 1e-5]]).build_algo()
    try:
        first = train_until(algo, lambda r: key in learner(r))
        assert learner(first)[key] > 1e-4
        train_until(algo, lambda r: r["env_runners"].get("num_env_steps_sampled_lifetime", 0) > 2000)
        result = train_until(algo, lambda r: key in learner(r))  # an iteration wholly past the schedule's end
        assert np.isfinite(learner(result)["policy_loss"])
        assert learner(result)[key] == pytest.approx(1e-5, rel=1e-3)
    finally:
        algo.stop()


@pytest.mark.slow
def test_kl_penalty_coefficient_adapts(ray_local):
    algo = small_config(use_kl_loss=True, kl_coeff=0.2, kl_target=1e-6).build_algo()
    try:
        result = train_until(algo, lambda r: learner(r).get("kl_coeff", 0.2) > 0.2)
        assert learner(result)["kl_coeff"] > 0.2  # measured KL far above the tiny target: β grows
    finally:
        algo.stop()


@pytest.mark.slow
@pytest.mark.parametrize("num_learners", [0, 1])
def test_redis_samples_reach_the_drivers_learner_by_reference_and_remote_learners_by_ref(
    ray_local, monkeypatch, num_learners
):
    import ray

    from algorithms.vtrace_ppo import VTracePPO
    from algorithms.vtrace_ppo.learner import InProcessEpisodes
    from tests.redis_server import RedisServer

    handed = []
    sample = VTracePPO._sample_and_get_connector_states

    def spy(self):
        out = sample(self)
        handed.extend(InProcessEpisodes if isinstance(r, InProcessEpisodes) else type(r) for r in out[0])
        return out

    monkeypatch.setattr(VTracePPO, "_sample_and_get_connector_states", spy)
    with RedisServer() as server:
        config = small_config(sample_queue=server.url, redis_key_prefix=f"learners-{num_learners}")
        algo = config.learners(num_learners=num_learners).build_algo()
        try:
            result = train_until(algo, lambda r: _updates(r) >= 3)
        finally:
            algo.stop()
    assert _updates(result) >= 3
    assert result["sample_queue"]["num_env_steps_received"] > 0
    assert handed and set(handed) == {InProcessEpisodes if num_learners == 0 else ray.ObjectRef}
    assert np.isfinite(learner(result)["policy_loss"])


def _finite_learner_state(algo) -> bool:
    import numpy as np

    state = algo.learner_group.get_state(components="learner/rl_module")["learner"]["rl_module"]["default_policy"]
    return all(np.isfinite(np.asarray(v)).all() for v in state.values())


def _filter_finite(algo) -> bool:
    import numpy as np
    from ray.rllib.utils.filter import RunningStat

    state = algo.env_runner_group.foreach_env_runner(
        lambda r: r.get_state(components="env_to_module_connector"), local_env_runner=False
    )[0]["env_to_module_connector"]
    stats = [s for agent in state["BatchMeanStdFilter"].values() for s in agent["running_stats"]]
    return bool(stats) and all(np.isfinite(RunningStat.from_state(s).mean).all() for s in stats)


@pytest.mark.slow
def test_non_finite_env_outputs_never_reach_the_filter_or_the_weights(ray_local):
    """1 % NaN observation entries and 0.5 % infinite rewards: repaired and counted by the runner, the
    observation filter and PopArt stay finite, and CartPole still learns."""
    from ray.tune.registry import register_env

    from tests.algorithms.flaky_env import FlakyCartPole

    register_env("FlakyCartPole", lambda cfg: FlakyCartPole(cfg))
    config = small_config(
        "FlakyCartPole", {"nan_obs": 0.01, "inf_reward": 0.005, "seed": 0}, normalize_observations=True
    ).debugging(seed=0)
    algo = config.build_algo()
    try:
        result = train_until(algo, lambda r: r["env_runners"].get("episode_return_mean", 0) > 60, max_iters=60)
        assert result["env_runners"]["num_env_steps_non_finite"] > 0
        assert result["env_runners"]["episode_return_mean"] > 60  # random ≈ 22
        assert _finite_learner_state(algo) and _filter_finite(algo)
    finally:
        algo.stop()


def test_a_non_finite_loss_skips_its_update_and_is_counted(ray_local, monkeypatch):
    """The driver's learner (same process): every other minibatch loss made NaN. Those updates are
    skipped and counted; the weights stay finite and the other updates go on."""
    import algorithms.vtrace_ppo.learner as learner_module

    calls = {"n": 0}
    real = learner_module.clipped_surrogate_loss

    def poisoned(*args, **kwargs):
        loss, clip_fraction = real(*args, **kwargs)
        calls["n"] += 1
        return (loss * float("nan") if calls["n"] % 2 else loss), clip_fraction

    monkeypatch.setattr(learner_module, "clipped_surrogate_loss", poisoned)
    algo = small_config(normalize_values=True).build_algo()
    try:
        result = train_until(
            algo,
            lambda r: r.get("learners", {}).get("__all_modules__", {}).get("num_updates_skipped_non_finite", 0) > 3,
        )
        modules = result["learners"]["__all_modules__"]
        assert modules["num_updates_skipped_non_finite"] > 3
        assert _finite_learner_state(algo)
        assert calls["n"] > 2 * modules["num_updates_skipped_non_finite"] - 2  # the others stepped
    finally:
        algo.stop()


def _assert_train_raises(config, error: type, match: str) -> None:
    """``train()`` of an algorithm built from ``config`` raises ``error`` within 30 iterations."""
    algo = config.build_algo()
    try:
        with pytest.raises(error, match=match):
            train_until(algo, lambda r: False, max_iters=30)
    finally:
        algo.stop()


def test_a_dead_learner_thread_ends_the_run(ray_local, monkeypatch):
    """An exception in the loss ends IMPALA's learner thread; sampling alone would go on. ``train()``
    raises instead, naming it."""
    import algorithms.vtrace_ppo.learner as learner_module
    from algorithms.vtrace_ppo.vtrace_ppo import LearnerFailedError

    calls = {"n": 0}
    real = learner_module.clipped_surrogate_loss

    def broken(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("a bug in the loss")
        return real(*args, **kwargs)

    monkeypatch.setattr(learner_module, "clipped_surrogate_loss", broken)
    _assert_train_raises(small_config(), LearnerFailedError, "learner thread died")


@pytest.mark.slow
def test_a_persistently_failing_env_ends_the_run_and_a_flaky_one_does_not(ray_local):
    from ray.tune.registry import register_env

    from algorithms.vtrace_ppo.vtrace_ppo import EnvFailingError
    from tests.algorithms.flaky_env import FlakyCartPole

    register_env("FlakyCartPole", lambda cfg: FlakyCartPole(cfg))
    flaky = small_config("FlakyCartPole", {"raise": 0.002, "seed": 0}).build_algo()
    try:
        result = train_until(flaky, lambda r: r["env_runners"].get("num_env_steps_sampled_lifetime", 0) > 20_000)
        assert result["env_runners"]["num_env_step_failures"] > 0  # failed steps, those sub-envs rebuilt, sampling on
        assert result["env_runners"]["num_env_steps_sampled_lifetime"] > 20_000
        assert result["fault_tolerance"]["num_remote_worker_restarts"] == 0  # no runner restart needed
    finally:
        flaky.stop()
    _assert_train_raises(small_config("FlakyCartPole", {"raise": 1.0}), EnvFailingError, r"failed \d+ steps in a row")


@pytest.mark.slow
def test_a_redis_outage_neither_stops_nor_stalls_training(ray_local):
    """redis-server stopped mid-run: the runners send their samples through Ray, the learner goes on
    training; once it is back, samples flow through Redis again."""
    from tests.redis_server import RedisServer

    def steps(r, *path):
        node = r
        for key in path:
            node = node.get(key, {}) if isinstance(node, dict) else {}
        return node if isinstance(node, (int, float)) else 0

    with RedisServer() as server:
        config = small_config(sample_queue=server.url, redis_key_prefix="outage", redis_retry_s=1.0)
        algo = config.build_algo()
        try:
            before = train_until(algo, lambda r: steps(r, "sample_queue", "num_env_steps_received") > 2000)
            server.stop()
            during = train_until(algo, lambda r: steps(r, "env_runners", "num_env_steps_sent_via_ray") > 3000)
            assert _updates(during) > _updates(before)  # the learner trained meanwhile
            server.start()
            received = steps(during, "sample_queue", "num_env_steps_received")
            after = train_until(algo, lambda r: steps(r, "sample_queue", "num_env_steps_received") > received + 2000)
        finally:
            algo.stop()
    assert steps(during, "env_runners", "num_env_steps_sent_via_ray") > 3000
    assert steps(during, "sample_queue", "num_failed_pops") > 0
    assert steps(after, "sample_queue", "num_env_steps_received") > received + 2000  # Redis again
    assert _updates(after) > _updates(during)


@pytest.mark.slow
def test_a_dead_remote_learner_ends_the_run(ray_local):
    """kill -9 of a remote learner's process: ``train()`` raises naming it (the other learners would
    otherwise wait for it in their all-reduce)."""
    import os
    import signal

    from algorithms.vtrace_ppo.vtrace_ppo import LearnerFailedError

    algo = small_config().learners(num_learners=1).build_algo()
    try:
        train_until(algo, lambda r: _updates(r) >= 1)
        pid = algo.learner_group.foreach_learner(lambda learner: os.getpid()).result_or_errors[0].get()
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(LearnerFailedError, match="learner 0"):
            train_until(algo, lambda r: False, max_iters=10)
    finally:
        algo.stop()
