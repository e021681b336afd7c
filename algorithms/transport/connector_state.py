"""Connector states on the wire: observation-filter statistics as plain arrays, never as RLlib's text.

RLlib's ``RunningStat.to_state`` stores each statistic as base64 text of an ``.npy`` file, which
``RunningStat.from_state`` loads with ``np.load(..., allow_pickle=True)``: text from outside the cluster
reaching it could run code. So the ``drover.weights`` message carries each running statistic as
``{num_pushes, num_pushes_delta, mean_array, mean_delta_array, sum_sq_diff_array,
sum_sq_diff_delta_array}`` with numeric arrays (msgpack extension 1, see ``trajectory_codec``), and a
receiver rebuilds RLlib's state from validated arrays with ``RunningStat.to_state`` itself: the only text
RLlib then loads is text this process wrote.
"""

from __future__ import annotations

from typing import Any

import numpy as np

ARRAYS = ("mean_array", "mean_delta_array", "sum_sq_diff_array", "sum_sq_diff_delta_array")
COUNTS = ("num_pushes", "num_pushes_delta")
MAX_TEXT = 64  # longer strings are refused in a received connector state: none of RLlib's states holds one


def _is_running_stat(x: Any) -> bool:
    return isinstance(x, dict) and set(ARRAYS) <= set(x)


def _walk(x: Any, leaf_dict: Any) -> Any:
    if _is_running_stat(x):
        return leaf_dict(x)
    if isinstance(x, dict):
        return {k: _walk(v, leaf_dict) for k, v in x.items()}
    if isinstance(x, list):
        return [_walk(v, leaf_dict) for v in x]
    if isinstance(x, tuple):
        return tuple(_walk(v, leaf_dict) for v in x)
    return x


def to_wire(state: Any) -> Any:
    """The sender's (own, trusted) connector state with each RLlib running statistic as arrays."""
    from ray.rllib.utils.filter import RunningStat

    def arrays(x: dict) -> dict:
        rs = RunningStat.from_state(x)
        return {**{k: int(x[k]) for k in COUNTS}, **{k: np.asarray(getattr(rs, k)) for k in ARRAYS}}

    return _walk(state, arrays)


def from_wire(state: Any) -> Any:
    """RLlib's connector state from a received one; ValueError (one line) for anything not plainly
    numeric where a statistic belongs, non-finite statistics, or a long string anywhere."""
    from ray.rllib.utils.filter import RunningStat

    def check_text(x: Any) -> Any:
        if isinstance(x, str) and len(x) > MAX_TEXT:
            raise ValueError(f"connector state holds a string of {len(x)} characters (at most {MAX_TEXT})")
        return x

    def running_stat(x: dict) -> dict:
        arrays = [x[k] for k in ARRAYS]
        if not all(isinstance(a, np.ndarray) and a.dtype.kind == "f" for a in arrays):
            raise ValueError("observation-filter statistics must be float arrays")
        if len({a.shape for a in arrays}) != 1 or not all(np.isfinite(a).all() for a in arrays):
            raise ValueError("observation-filter statistics of unequal shapes or not finite")
        if not all(type(x.get(k)) is int and x[k] >= 0 for k in COUNTS):
            raise ValueError("observation-filter counts must be non-negative ints")
        rs = RunningStat(arrays[0].shape)
        rs.num_pushes, rs.num_pushes_delta = x["num_pushes"], x["num_pushes_delta"]
        for k, a in zip(ARRAYS, arrays, strict=True):
            setattr(rs, k, a.astype(np.float64))
        return rs.to_state()

    def walk(x: Any) -> Any:
        if _is_running_stat(x):
            return running_stat(x)
        if isinstance(x, dict):
            return {check_text(k): walk(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return type(x)(walk(v) for v in x)
        return check_text(x)

    return walk(state)
