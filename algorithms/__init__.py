"""Drover's algorithms: V-trace maths, PPO losses, the actor-critic RLModule, the V-trace PPO learner,
config and algorithm, and the learner's sample queue. Importing it registers ``"VTracePPO"`` with Tune."""

from __future__ import annotations

from ray.tune.registry import register_trainable

from algorithms.algorithm import VTracePPO
from algorithms.config import VTracePPOConfig

register_trainable("VTracePPO", VTracePPO)

__all__ = ["VTracePPO", "VTracePPOConfig"]
