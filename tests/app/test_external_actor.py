"""An external actor (a plain process outside Ray) feeds the learner through Redis while VTracePPO
trains with the Redis sample queue."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import redis

from app.experiment import Experiment
from tests.redis_server import RedisServer

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def test_learner_trains_on_runner_and_external_samples_via_redis(ray_local):
    with RedisServer() as server:
        experiment = Experiment(
            env="CartPole-v1",
            seed=0,
            sample_queue=server.url,
            overrides={"model": {"actor_hiddens": [32], "critic_hiddens": [32]}},
        )
        algo = experiment.build_config().build_algo()
        actor = None
        try:
            first = algo.train()  # publishes the first weights
            actor = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "app.external_actor",
                    "--sample-queue",
                    server.url,
                    "--num-envs",
                    "2",
                    "--wait-s",
                    "60",
                ],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,
            )
            raw = redis.Redis.from_url(server.url)
            raw.rpush("drover:trajectories", b"\x93garbage")  # a malformed message arrives too
            raw.rpush("drover:trajectory_steps", 1)
            results = [algo.train() for _ in range(40)]
            queue = results[-1]["sample_queue"]
            if queue["num_env_steps_received_external"] == 0:
                results += [algo.train() for _ in range(40)]
                queue = results[-1]["sample_queue"]
            published = int(raw.hget("drover:weights", "version"))
        finally:
            if actor is not None:
                actor.terminate()
                out = actor.communicate(timeout=60)[0]
            algo.stop()
    assert actor.returncode == 0, out[-3000:]
    assert "external actor: done" in out
    assert queue["num_env_steps_received_external"] > 0, out[-2000:]
    assert queue["num_messages_rejected"] == 1
    assert queue["num_env_steps_received"] > queue["num_env_steps_received_external"]  # runners' samples too
    learner = results[-1]["learners"]
    assert learner["__all_modules__"]["num_learner_updates"] > first.get("learners", {}).get("__all_modules__", {}).get(
        "num_learner_updates", 0
    )
    assert published >= 5  # the weights the external actor pulls keep moving
    returns = [r["env_runners"].get("episode_return_mean", 0) for r in results]
    assert max(returns) > 40, returns  # training on what came through Redis improves the policy (random ≈ 22)


def test_external_actor_rejects_a_url_without_password():
    proc = subprocess.run(
        [sys.executable, "-m", "app.external_actor", "--sample-queue", "redis://127.0.0.1:1/0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "RAY_ADDRESS": ""},
    )
    assert proc.returncode == 2 and "a password is required" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
