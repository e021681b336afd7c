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
