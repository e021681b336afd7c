"""An external actor (a plain process outside Ray) feeds the learner through Redis while VTracePPO
trains with the Redis sample queue."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import redis

from app.experiment import Experiment
from tests.redis_server import RedisServer

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow
LEARNED = 50.0  # an episode return mean (RLlib's window of recent episodes) far above random play's ≈ 22


class _Actor:
    """``python -m app.external_actor`` with two envs, pushing to ``url``; a thread collects its output."""

    def __init__(self, url: str, *extra: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app.external_actor", "--sample-queue", url, "--num-envs", "2", "--wait-s", "60"]
            + list(extra),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout or ()), daemon=True)
        self._reader.start()

    def has_pushed(self) -> bool:
        """Whether a progress line (``external actor: N steps | ...``) or its last line (``external actor:
        done, ...``, after ``--max-steps``) has come: it has pushed samples."""
        return any(" steps | " in line or line.startswith("external actor: done") for line in list(self.lines))

    def stop(self) -> str:
        """SIGTERM (the actor stops after its current sample), then its output; SIGKILL to its process
        group if it has not stopped within a minute."""
        self.proc.terminate()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            raise
        self._reader.join(timeout=10)
        return "".join(self.lines)


def _train_until(algo, actors: list[_Actor], learned: float, env_steps: int, max_iterations: int = 500) -> list[dict]:
    """Iterations until some episode mean has passed ``learned``, every actor has pushed and some of the
    learner's steps were external, or until the learner has taken ``env_steps`` in from Redis (the
    runners' and the actors'), or an actor has failed (exited non-zero: the caller's assertions show its
    output; one that ran out its ``--max-steps`` exits 0).

    A budget in env steps, not iterations: an iteration holds fewer steps on a loaded machine, and the
    actors' first samples come after their start-up (seconds of imports), not after N iterations. The
    steps the learner received, not those the run's own runner sampled: the two actors outrun it for
    the CPU, and its share of it varies from run to run several times over."""
    results: list[dict] = []
    best = -math.inf
    while len(results) < max_iterations:
        results.append(algo.train())
        if any(a.proc.poll() not in (None, 0) for a in actors):
            break
        best = max(best, results[-1]["env_runners"].get("episode_return_mean", -math.inf))
        queue = results[-1]["sample_queue"]
        fed = queue["num_env_steps_received_external"] > 0 and all(a.has_pushed() for a in actors)
        if (fed and best > learned) or queue["num_env_steps_received"] >= env_steps:
            break
    return results


def _pushed(out: str) -> int:
    """The env steps an actor's last line says it pushed (``external actor: done, N env steps pushed``)."""
    line = [ln for ln in out.splitlines() if ln.startswith("external actor: done")][-1]
    return int(line.split(",")[1].split()[0].replace(",", ""))


def test_learner_trains_on_runner_and_external_samples_via_redis(ray_local, tmp_path):
    """Two external actors feed the learner through Redis beside the run's own runners: one acts with the
    weights it pulls from Redis, one with a ``drover export --stochastic`` file (``--policy``, behaviour
    log-probabilities from the graph); a malformed message is rejected; training improves the policy
    with finite figures (with the observation filter, whose statistics travel as plain arrays)."""

    from app.policy.export import export_policy
    from app.train import save_checkpoint

    with RedisServer() as server:
        experiment = Experiment(
            env="CartPole-v1",
            seed=0,
            sample_queue=server.url,
            overrides={
                "model": {"actor_hiddens": [32], "critic_hiddens": [32]},
                "training": {"normalize_observations": True},
            },
        )
        # Ray is already up (ray_local): its workers cannot get $REDIS_PASSWORD any more, so the config
        # keeps the URL's password here (drover train moves it into the workers' environment instead).
        algo = experiment.build_config().training(sample_queue=server.url).build_algo()
        actors: list[_Actor] = []
        outs: list[str] = []
        try:
            first = algo.train()  # publishes the first weights
            checkpoint = Path(save_checkpoint(algo, experiment, tmp_path / "checkpoints" / "final"))
            policy = tmp_path / "policy.onnx"
            spec = export_policy(checkpoint, "onnx", policy, deterministic=False)
            assert not spec["deterministic"] and spec["env"] == "CartPole-v1"
            # The file's policy is the first iteration's (near random) and never changes: the actor acting
            # with it stops after --max-steps, so its stale samples do not make up most of each batch.
            actors = [_Actor(server.url), _Actor(server.url, "--policy", str(policy), "--max-steps", "5000")]
            raw = redis.Redis.from_url(server.url)
            raw.rpush("drover:trajectories", b"\x93garbage")  # a malformed message arrives too
            raw.rpush("drover:trajectory_steps", 1)
            results = _train_until(algo, actors, learned=LEARNED, env_steps=300_000)
            queue = results[-1]["sample_queue"]
            published = int(raw.hget("drover:weights", "version"))
        finally:
            outs = [actor.stop() for actor in actors]
            algo.stop()
    for actor, out in zip(actors, outs, strict=True):
        assert actor.proc.returncode == 0 and "external actor: done" in out, out[-3000:]
        assert _pushed(out) > 0, out[-2000:]  # each actor's trajectories went in
    assert queue["num_env_steps_received_external"] > 0
    assert queue["num_messages_rejected"] == 1
    assert queue["num_env_steps_received"] > queue["num_env_steps_received_external"]  # runners' samples too
    learner = results[-1]["learners"]
    assert learner["__all_modules__"]["num_learner_updates"] > first.get("learners", {}).get("__all_modules__", {}).get(
        "num_learner_updates", 0
    )
    assert published >= 5  # the weights the external actor pulls keep moving
    # An iteration in which no episode ended reports NaN (RLlib's empty window).
    returns = [r["env_runners"].get("episode_return_mean", math.nan) for r in results]
    # Training on what came through Redis improves the policy (random ≈ 22).
    assert max(x for x in returns if math.isfinite(x)) > LEARNED, returns

    # An iteration whose learner reported nothing (IMPALA collects the learner thread's metrics every
    # BATCHES_PER_AGGREGATION updates) keeps the keys with NaN (RLlib's empty window): only iterations
    # whose update count grew carry this iteration's figures.
    def updates(r: dict) -> int:
        return int(r.get("learners", {}).get("__all_modules__", {}).get("num_learner_updates", 0))

    stats = [
        r["learners"]["default_policy"]
        for before, r in zip([first, *results], results, strict=False)
        if updates(r) > updates(before)
    ]
    assert stats, [sorted(r.get("learners", {})) for r in results]
    for key in ("rho_mean", "policy_loss", "vf_loss", "entropy"):
        values = [float(s[key]) for s in stats]
        assert all(math.isfinite(v) for v in values), (key, values)
    # KL(μ ‖ π) against the exported (older) policy grows as π sharpens and can reach inf once a
    # probability underflows in RLlib's Categorical KL (a diagnostic here: use_kl_loss is off); never NaN.
    assert all(float(s["mean_kl"]) >= 0 for s in stats), [s["mean_kl"] for s in stats]
    assert all(float(s["rho_mean"]) > 0 for s in stats)


def test_external_actor_rejects_a_url_without_password():
    proc = subprocess.run(
        [sys.executable, "-m", "app.external_actor", "--sample-queue", "redis://127.0.0.1:1/0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={k: v for k, v in {**os.environ, "RAY_ADDRESS": ""}.items() if k != "REDIS_PASSWORD"},
    )
    assert proc.returncode == 2 and "a password is required" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
