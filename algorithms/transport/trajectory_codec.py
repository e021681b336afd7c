"""The wire format of the Redis sample queue: msgpack with raw numpy buffers, schema-versioned, no pickle.

A message is a msgpack map ``{"schema": NAME, "version": VERSION, ...}``. NumPy arrays travel as
msgpack extension 1 holding ``[dtype, shape, buffer]`` (dtype restricted to bool, int, uint and float
kinds, buffer size checked against the shape); tuples as extension 2. Two schemas:

- ``drover.trajectories`` v1: the episode chunks of one ``sample()`` call (``episodes``: a list of
  maps with ``id``, ``t_started``, ``lookback`` and the ``observations``, ``actions``, ``rewards``,
  ``extra_model_outputs`` arrays including the lookback steps, plus ``terminated`` / ``truncated``),
  the sender's ``weights_version`` and ``source``.
- ``drover.weights`` v1: ``version`` (the learner's weights sequence number), ``module`` (parameter
  name → array), ``connectors`` (the env-to-module / module-to-env connector states, e.g. the
  observation filter's statistics) and ``experiment`` (what an external actor needs to rebuild the
  env, the connectors and the RLModule).

Anything else — not msgpack, another schema or version, a bad array, a payload over the size limit —
raises :class:`CodecError` whose ``reason`` names the rejection counter it belongs to.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

TRAJECTORIES = "drover.trajectories"
WEIGHTS = "drover.weights"
VERSION = 1
_ARRAY, _TUPLE = 1, 2
_KINDS = "biuf"
DEFAULT_MAX_BYTES = 64 * 2**20


class CodecError(ValueError):
    """A payload that is rejected; ``reason`` is one of ``malformed``, ``wrong_version``, ``oversized``."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


def _default(obj: Any) -> msgpack.ExtType:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in _KINDS:
            raise TypeError(f"array dtype {obj.dtype} cannot be sent; allowed kinds: bool, int, uint, float")
        array = np.ascontiguousarray(obj)
        return msgpack.ExtType(_ARRAY, msgpack.packb([array.dtype.str, list(array.shape), array.tobytes()]))
    if isinstance(obj, np.generic):
        return _default(np.asarray(obj))
    if isinstance(obj, tuple):
        return msgpack.ExtType(_TUPLE, msgpack.packb(list(obj), default=_default, strict_types=True))
    if hasattr(obj, "detach"):  # torch tensors
        return _default(obj.detach().cpu().numpy())
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code == _TUPLE:
        return tuple(msgpack.unpackb(data, ext_hook=_ext_hook, raw=False, strict_map_key=True))
    if code != _ARRAY:
        raise CodecError("malformed", f"unknown msgpack extension {code}")
    dtype_str, shape, buffer = msgpack.unpackb(data, raw=False)
    dtype = np.dtype(dtype_str)
    if dtype.kind not in _KINDS or dtype.hasobject:
        raise CodecError("malformed", f"array dtype {dtype_str!r} not allowed")
    if not all(isinstance(n, int) and n >= 0 for n in shape):
        raise CodecError("malformed", f"bad array shape {shape!r}")
    if math.prod(shape) * dtype.itemsize != len(buffer):
        raise CodecError("malformed", f"array buffer of {len(buffer)} bytes does not match {dtype_str}{shape}")
    return np.frombuffer(buffer, dtype=dtype).reshape(shape).copy()


def pack(schema: str, body: dict[str, Any]) -> bytes:
    return msgpack.packb({"schema": schema, "version": VERSION, **body}, default=_default, strict_types=True)


def unpack(payload: bytes, schema: str, max_bytes: int = DEFAULT_MAX_BYTES) -> dict[str, Any]:
    """Decode a message of ``schema``; CodecError for anything else."""
    if len(payload) > max_bytes:
        raise CodecError("oversized", f"{len(payload)} bytes > limit {max_bytes}")
    try:
        message = msgpack.unpackb(payload, ext_hook=_ext_hook, raw=False, strict_map_key=True)
    except CodecError:
        raise
    except Exception as err:  # msgpack raises several types for garbage
        raise CodecError("malformed", f"not a msgpack message ({type(err).__name__})") from None
    if not isinstance(message, dict) or message.get("schema") != schema:
        got = message.get("schema") if isinstance(message, dict) else type(message).__name__
        raise CodecError("malformed", f"expected schema {schema!r}, got {got!r}")
    if message.get("version") != VERSION:
        raise CodecError("wrong_version", f"{schema} version {message.get('version')!r}; supported: {VERSION}")
    return message


# --- trajectories ---------------------------------------------------------------------------------
def _buffer_data(buffer) -> Any:
    return buffer.data if isinstance(buffer.data, (np.ndarray, dict)) else np.asarray(buffer.data)


def encode_episodes(episodes: list, weights_version: int, source: str) -> bytes:
    """The episode chunks of one ``sample()`` call (numpy-ised ``SingleAgentEpisode`` objects)."""
    out = []
    for ep in episodes:
        if not isinstance(ep.observations.data, np.ndarray):
            raise TypeError("episodes must be numpy-ised with array observations (flattened by the connectors)")
        out.append(
            {
                "id": ep.id_,
                "t_started": int(ep.t_started),
                "lookback": int(ep.observations.lookback),
                "observations": ep.observations.data,
                "actions": _buffer_data(ep.actions),
                "rewards": _buffer_data(ep.rewards),
                "extra_model_outputs": {k: _buffer_data(v) for k, v in ep.extra_model_outputs.items()},
                "terminated": bool(ep.is_terminated),
                "truncated": bool(ep.is_truncated),
            }
        )
    return pack(TRAJECTORIES, {"weights_version": int(weights_version), "source": source, "episodes": out})


def decode_episodes(payload: bytes, max_bytes: int = DEFAULT_MAX_BYTES) -> tuple[dict[str, Any], list]:
    """``(header, episodes)``: the message's ``weights_version``/``source`` and ``SingleAgentEpisode`` objects."""
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    message = unpack(payload, TRAJECTORIES, max_bytes)
    episodes = []
    try:
        for e in message["episodes"]:
            n_obs = len(e["observations"])
            lookback = e["lookback"]
            if not (isinstance(lookback, int) and 0 <= lookback < n_obs) or len(e["rewards"]) != n_obs - 1:
                raise CodecError("malformed", "inconsistent episode lengths")

            def buf(data: Any, lb: int = lookback) -> dict[str, Any]:
                return {"data": data, "lookback": lb, "finalized": True, "space": None}

            state = {
                "id_": str(e["id"]),
                "agent_id": None,
                "module_id": None,
                "multi_agent_episode_id": None,
                "observations": buf(e["observations"]),
                "actions": buf(e["actions"]),
                "rewards": buf(e["rewards"]),
                "infos": {"data": [{} for _ in range(n_obs)], "lookback": lookback, "finalized": False, "space": None},
                "extra_model_outputs": {k: buf(v) for k, v in e["extra_model_outputs"].items()} or None,
                "is_terminated": bool(e["terminated"]),
                "is_truncated": bool(e["truncated"]),
                "t_started": int(e["t_started"]),
                "t": int(e["t_started"]) + n_obs - 1 - lookback,
                "_observation_space": None,
                "_action_space": None,
                "_start_time": None,
                "_last_step_time": None,
                "custom_data": {},
            }
            episodes.append(SingleAgentEpisode.from_state(state))
    except CodecError:
        raise
    except (KeyError, TypeError, ValueError) as err:
        raise CodecError("malformed", f"bad episode field ({type(err).__name__}: {err})") from None
    header = {"weights_version": message.get("weights_version"), "source": message.get("source")}
    return header, episodes


# --- weights --------------------------------------------------------------------------------------
def encode_weights(version: int, module_state: dict[str, Any], connectors: dict[str, Any], experiment: dict) -> bytes:
    module = {k: np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v) for k, v in module_state.items()}
    return pack(
        WEIGHTS, {"weights_version": int(version), "module": module, "connectors": connectors, "experiment": experiment}
    )


def decode_weights(payload: bytes, max_bytes: int = DEFAULT_MAX_BYTES) -> dict[str, Any]:
    message = unpack(payload, WEIGHTS, max_bytes)
    for key in ("weights_version", "module", "connectors", "experiment"):
        if key not in message:
            raise CodecError("malformed", f"weights message without {key!r}")
    return message
