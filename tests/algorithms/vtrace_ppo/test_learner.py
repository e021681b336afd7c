"""VTracePPOTorchLearner.update: episodes handed over in the driver's process are taken by reference."""

from __future__ import annotations

from ray.rllib.algorithms.impala.impala_learner import IMPALALearner
from ray.rllib.core.learner.training_data import TrainingData

from algorithms.vtrace_ppo.learner import InProcessEpisodes, VTracePPOTorchLearner


class _Episode:
    """A stand-in: ``update`` only moves episodes."""

    def __init__(self, i: int) -> None:
        self.i = i

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Episode) and other.i == self.i


def _update(monkeypatch, training_data: TrainingData) -> TrainingData:
    """Run the learner's ``update`` up to IMPALA's (which would resolve refs and enqueue the batch)."""
    seen = {}
    monkeypatch.setattr(IMPALALearner, "update", lambda self, training_data, **kw: seen.setdefault("td", training_data))
    VTracePPOTorchLearner.__new__(VTracePPOTorchLearner).update(training_data, timesteps={})
    return seen["td"]


def test_in_process_episodes_are_taken_by_reference_next_to_object_refs(ray_local, monkeypatch):
    a, b, c, d = (_Episode(i) for i in range(4))
    refs = [InProcessEpisodes([a, b]), ray_local.put([c]), InProcessEpisodes([d])]
    td = _update(monkeypatch, TrainingData(episodes_refs=refs))
    assert td.episodes_refs is None
    assert td.episodes == [a, b, d, c]  # the in-process ones, then the resolved ref's
    assert td.episodes[0] is a and td.episodes[2] is d  # not copied


def test_object_refs_alone_are_left_to_rllib(ray_local, monkeypatch):
    refs = [ray_local.put([_Episode(0)])]
    td = _update(monkeypatch, TrainingData(episodes_refs=refs))
    assert td.episodes_refs == refs and td.episodes is None


def test_batch_statistics_cover_every_minibatch():
    """PopArt and the adaptive β take the whole batch: two minibatches with different targets and KLs."""
    import torch

    from algorithms.ops.popart import PopArt
    from algorithms.vtrace_ppo.learner import BatchStatistics

    stats = BatchStatistics()
    stats.add(torch.full((30,), 10.0), torch.tensor(0.1))
    stats.add(torch.full((10,), -10.0), torch.tensor(0.5))
    targets, kl = stats.whole_batch()
    assert targets.numel() == 40 and abs(kl - (30 * 0.1 + 10 * 0.5) / 40) < 1e-6
    mean, std, head = torch.zeros(1), torch.ones(1), torch.nn.Linear(4, 1)
    PopArt(beta=1.0).update(targets, mean, std, head)  # β = 1: the statistics become the batch's
    assert abs(float(mean) - 5.0) < 1e-4  # (30·10 − 10·10) / 40, not the last minibatch's −10
    assert BatchStatistics().whole_batch()[0].numel() == 0


def _learner(**training) -> VTracePPOTorchLearner:
    """A learner of a small CartPole module, built in this process (no Ray actor)."""
    import gymnasium as gym

    from algorithms.vtrace_ppo import VTracePPOConfig

    config = (
        VTracePPOConfig()
        .environment("CartPole-v1")
        .training(train_batch_size_per_learner=64, **training)
        .rl_module(model_config={"actor_hiddens": [8], "critic_hiddens": [8]})
    )
    return config.build_learner(env=gym.make("CartPole-v1"))


def test_the_proximal_policy_follows_the_weights_as_an_ewma_and_is_checkpointed():
    """θ_prox ← τ θ + (1 − τ) θ_prox after an update; π_prox's log-probabilities come from θ_prox; the
    learner state carries θ_prox to a fresh learner."""
    import torch
    from ray.rllib.core.columns import Columns
    from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO

    from algorithms.vtrace_ppo.learner import PROX_LOGP, PROX_POLICY, BatchStatistics

    tau, mid = 0.25, "default_policy"
    lrn = _learner(tau=tau)
    module = lrn.module[mid].unwrapped()
    prox = lrn._prox_policy(mid)
    before = {k: v.clone() for k, v in prox.state_dict().items()}
    with torch.no_grad():
        for p in module.actor.parameters():
            p.add_(1.0)
    stats = lrn._batch_stats.setdefault(mid, BatchStatistics())  # what the loss leaves for a trained module
    stats.add(torch.zeros(4), torch.tensor(0.0))
    lrn.after_gradient_based_update(timesteps={})
    for k, v in module.state_dict().items():
        assert torch.allclose(prox.state_dict()[k], tau * v + (1 - tau) * before[k]), k

    obs = torch.randn(16, 4)
    batch = {
        Columns.OBS: obs,
        Columns.ACTIONS: torch.randint(0, 2, (16,)),
        Columns.LOSS_MASK: torch.ones(16),
        WEIGHTS_SEQ_NO: torch.zeros(16),
    }
    lrn._prepare_batch(mid, batch)
    logits = prox.actor(obs)
    expected = torch.distributions.Categorical(logits=logits).log_prob(batch[Columns.ACTIONS])
    assert torch.allclose(batch[PROX_LOGP], expected, atol=1e-5)
    current = torch.distributions.Categorical(logits=module.actor(obs)).log_prob(batch[Columns.ACTIONS])
    assert not torch.allclose(batch[PROX_LOGP], current, atol=1e-3)  # not the current policy's

    state = lrn.get_state()
    fresh = _learner(tau=tau)
    fresh.set_state(state)
    for k, v in fresh._prox_policy(mid).state_dict().items():
        assert torch.equal(v, prox.state_dict()[k]), k
    assert PROX_POLICY not in lrn.get_state(components="rl_module")  # weight broadcasts stay lean

    assert _learner(tau=1.0)._prox_policy(mid) is None  # τ = 1: π_prox is the policy itself
