"""Drover's algorithms, by layer:

- ``ops``: the maths (V-trace, PPO loss terms, PopArt): pure torch, importable without Ray;
- ``vtrace_ppo``: the RLlib algorithm: config and algorithm, learner, RLModule, settings;
- ``sampling``: the env runner and its batched connector pieces, the observation filter;
- ``transport``: how samples reach the learner: its in-queue, the Redis queue, wire format, runner spec;
- ``rllib_compat``: every use of RLlib's private API.

``from algorithms import VTracePPO, VTracePPOConfig`` imports the algorithm (and registers
``"VTracePPO"`` with Tune); ``import algorithms.ops`` alone imports neither Ray nor RLlib.
"""

from __future__ import annotations

from typing import Any

__all__ = ["VTracePPO", "VTracePPOConfig"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from algorithms import vtrace_ppo

        return getattr(vtrace_ppo, name)
    raise AttributeError(f"module 'algorithms' has no attribute {name!r}")
