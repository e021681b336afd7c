"""The V-trace PPO algorithm on RLlib's new API stack: config + algorithm (``vtrace_ppo``), the learner
(loss on IMPALA's learner thread), the actor-critic RLModule and the settings they share
(``settings``: stdlib only, so the docs can be generated without importing Ray)."""

from __future__ import annotations

from typing import Any

__all__ = ["VTracePPO", "VTracePPOConfig"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from algorithms.vtrace_ppo import vtrace_ppo

        return getattr(vtrace_ppo, name)
    raise AttributeError(f"module 'algorithms.vtrace_ppo' has no attribute {name!r}")
