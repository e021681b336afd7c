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
