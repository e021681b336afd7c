"""The random-number state of a sampling process, for checkpoints: without it a resumed run replays the
random streams of the run's start (the same exploration noise, the same scenarios after each reset).

What is captured: Python's ``random``, NumPy's global generator, torch's CPU generator (RLlib's action
sampling draws from it) and each sub-env's ``np_random`` (gymnasium's per-env generator: scenarios,
initial states). The state is plain Python and NumPy values; it travels inside Ray and into RLlib's
checkpoint (``VTracePPO.get_state``), never across an outside boundary.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

VERSION = 1


def sub_envs(vector_env: Any) -> list[Any]:
    """The sub-envs of a (wrapped) gymnasium vector env, innermost ``envs`` list; [] if it has none."""
    env = vector_env
    while env is not None and not hasattr(env, "envs"):
        env = getattr(env, "env", None)
    return list(env.envs) if env is not None else []


def capture(envs: list[Any]) -> dict[str, Any]:
    return {
        "version": VERSION,
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state().numpy().copy(),
        "envs": [env.unwrapped.np_random.bit_generator.state for env in envs],
    }


def restore(state: dict[str, Any] | None, envs: list[Any]) -> bool:
    """Set what :func:`capture` returned; False (nothing set) for a state of another version or env count."""
    if not state or state.get("version") != VERSION or len(state["envs"]) != len(envs):
        return False
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(torch.from_numpy(np.asarray(state["torch"], dtype=np.uint8)))
    for env, env_state in zip(envs, state["envs"], strict=True):
        env.unwrapped.np_random.bit_generator.state = env_state
    return True
