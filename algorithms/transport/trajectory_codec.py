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

Anything else raises :class:`CodecError`, whose ``reason`` names the rejection counter it belongs to,
and nothing else: decoding is bounded before it allocates (``oversized``: a payload over the size limit;
``too_deep``: containers nested over ``MAX_DEPTH``, which would otherwise recurse through the tuple
extension until the C stack overflows; ``too_large``: over ``MAX_ELEMENTS`` container elements in all, so
a small payload of empty containers cannot expand to gigabytes), ``malformed`` (not msgpack, a bad array,
a missing or ill-typed field), ``wrong_version``, and — checked against the receiver's
:class:`EpisodeSpec` — ``wrong_shape`` (observations, actions, rewards or model outputs whose dtype or
shape the learner does not expect) and ``non_finite`` (NaN or ±inf anywhere in an episode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

TRAJECTORIES = "drover.trajectories"
WEIGHTS = "drover.weights"
VERSION = 1
_ARRAY, _TUPLE = 1, 2
_KINDS = "biuf"
DEFAULT_MAX_BYTES = 64 * 2**20
MAX_DEPTH = 32
MAX_ELEMENTS = 200_000
MAX_NDIM = 8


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


class _Decoder:
    """One message's decoding budget: nesting depth and the number of container elements."""

    def __init__(self, max_depth: int = MAX_DEPTH, max_elements: int = MAX_ELEMENTS) -> None:
        self.max_depth, self.max_elements = max_depth, max_elements
        self.depth, self.elements = 0, 0

    def unpackb(self, data: bytes) -> Any:
        self.depth += 1
        try:
            if self.depth > self.max_depth:
                raise CodecError("too_deep", f"containers nested over {self.max_depth} levels")
            return msgpack.unpackb(
                data,
                ext_hook=self._ext_hook,
                list_hook=self._count,
                object_hook=self._count_map,
                raw=False,
                strict_map_key=False,  # RLlib's single-agent states key by None; _count_map checks keys
                max_array_len=self.max_elements,
                max_map_len=self.max_elements,
            )
        finally:
            self.depth -= 1

    def _count(self, container: Any) -> Any:
        self.elements += len(container) + 1
        if self.elements > self.max_elements:
            raise CodecError("too_large", f"over {self.max_elements} container elements")
        return container

    def _count_map(self, container: dict) -> dict:
        if not all(k is None or type(k) in (str, int) for k in container):
            raise CodecError("malformed", "map keys must be strings, ints or nil")
        return self._count(container)

    def _ext_hook(self, code: int, data: bytes) -> Any:
        if code == _TUPLE:
            items = self.unpackb(data)
            if not isinstance(items, list):
                raise CodecError("malformed", "tuple extension without a list")
            return tuple(items)
        if code != _ARRAY:
            raise CodecError("malformed", f"unknown msgpack extension {code}")
        try:
            dtype_str, shape, buffer = msgpack.unpackb(data, raw=False, max_array_len=3 + MAX_NDIM)
        except Exception:
            raise CodecError("malformed", "array extension is not [dtype, shape, buffer]") from None
        if not (isinstance(dtype_str, str) and isinstance(shape, list) and isinstance(buffer, bytes)):
            raise CodecError("malformed", "array extension is not [dtype, shape, buffer]")
        try:
            dtype = np.dtype(dtype_str)
        except (TypeError, ValueError):
            raise CodecError("malformed", f"array dtype {dtype_str[:32]!r} not allowed") from None
        if dtype.kind not in _KINDS or dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
            raise CodecError("malformed", f"array dtype {dtype_str[:32]!r} not allowed")
        if len(shape) > MAX_NDIM or not all(type(n) is int and n >= 0 for n in shape):
            raise CodecError("malformed", f"bad array shape {shape[:MAX_NDIM]!r}")
        if math.prod(shape) * dtype.itemsize != len(buffer):
            raise CodecError("malformed", f"array buffer of {len(buffer)} bytes does not match {dtype_str}{shape}")
        return np.frombuffer(buffer, dtype=dtype).reshape(shape).copy()


def pack(schema: str, body: dict[str, Any]) -> bytes:
    return msgpack.packb({"schema": schema, "version": VERSION, **body}, default=_default, strict_types=True)


def unpack(payload: bytes, schema: str, max_bytes: int = DEFAULT_MAX_BYTES) -> dict[str, Any]:
    """Decode a message of ``schema``; CodecError for anything else."""
    if len(payload) > max_bytes:
        raise CodecError("oversized", f"{len(payload)} bytes > limit {max_bytes}")
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CodecError("malformed", f"payload of type {type(payload).__name__}")
    try:
        message = _Decoder().unpackb(payload)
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


@dataclass(frozen=True)
class EpisodeSpec:
    """What the receiving learner accepts: per-step shapes and dtype kinds of each episode column.

    ``actions`` holds one ``(shape, kinds)`` per leaf of the action space (Dict/Tuple spaces in
    ``tree.flatten`` order); ``extra_model_outputs`` the per-step ``(shape, kinds)`` of each model output
    the runner may record (``action_logp`` required).
    """

    observation_shape: tuple[int, ...]
    actions: tuple[tuple[tuple[int, ...], str], ...]
    extra_model_outputs: dict[str, tuple[tuple[int, ...], str]] = field(
        default_factory=lambda: {"action_logp": ((), "f")}
    )

    @classmethod
    def from_spaces(cls, observation_space: Any, action_space: Any) -> EpisodeSpec:
        """The spec of a module's (flattened, normalised) observation space and the env's action space."""
        import gymnasium as gym
        import tree

        leaves, dist_dim = [], 0
        for space in tree.flatten(_space_struct(action_space)):
            if isinstance(space, gym.spaces.Discrete):
                leaves.append(((), "iu"))
                dist_dim += int(space.n)
            elif isinstance(space, gym.spaces.MultiDiscrete):
                leaves.append((tuple(space.shape), "iu"))
                dist_dim += int(np.sum(space.nvec))
            elif isinstance(space, gym.spaces.Box):
                leaves.append((tuple(space.shape), "f"))
                dist_dim += 2 * int(np.prod(space.shape))
            else:
                raise ValueError(f"action space {space} has no episode spec")
        return cls(
            observation_shape=tuple(observation_space.shape),
            actions=tuple(leaves),
            extra_model_outputs={
                "action_logp": ((), "f"),
                "action_dist_inputs": ((dist_dim,), "f"),
                "weights_seq_no": ((), "iu"),  # the weights version that acted (RLlib's runner records it)
            },
        )


def _space_struct(space: Any) -> Any:
    import gymnasium as gym

    if isinstance(space, gym.spaces.Dict):
        return {k: _space_struct(s) for k, s in space.spaces.items()}
    if isinstance(space, gym.spaces.Tuple):
        return tuple(_space_struct(s) for s in space.spaces)
    return space


def _check_column(name: str, value: Any, steps: int, shape: tuple[int, ...], kinds: str) -> None:
    if not isinstance(value, np.ndarray):
        raise CodecError("malformed", f"{name} is {type(value).__name__}, not an array")
    if value.shape != (steps, *shape) or value.dtype.kind not in kinds:
        raise CodecError("wrong_shape", f"{name} of {value.dtype}{value.shape}; expected {kinds}{(steps, *shape)}")
    if value.dtype.kind == "f" and not np.isfinite(value).all():
        raise CodecError("non_finite", f"{name} holds NaN or inf")


def _check_episode(e: Any, spec: EpisodeSpec | None) -> int:
    """The number of observations of a valid episode map ``e``; CodecError otherwise."""
    import tree

    if not isinstance(e, dict):
        raise CodecError("malformed", f"episode is {type(e).__name__}, not a map")
    missing = {"id", "t_started", "lookback", "observations", "actions", "rewards", "extra_model_outputs"} - set(e)
    if missing:
        raise CodecError("malformed", f"episode without {sorted(missing)}")
    obs = e["observations"]
    if not isinstance(obs, np.ndarray) or obs.ndim < 1:
        raise CodecError("malformed", "observations are not an array")
    n_obs, lookback = len(obs), e["lookback"]
    if not (type(lookback) is int and 0 <= lookback < n_obs) or type(e["t_started"]) is not int:
        raise CodecError("malformed", "bad lookback or t_started")
    if not (isinstance(e["id"], str) and len(e["id"]) <= 256):
        raise CodecError("malformed", "bad episode id")
    if not isinstance(e["extra_model_outputs"], dict):
        raise CodecError("malformed", "extra_model_outputs is not a map")
    steps = n_obs - 1
    if spec is None:  # structure only
        _check_column("rewards", e["rewards"], steps, (), "fiu")
        return n_obs
    _check_column("observations", obs, n_obs, spec.observation_shape, "fiub")
    _check_column("rewards", e["rewards"], steps, (), "fiu")
    try:
        actions = tree.flatten(e["actions"])
    except (TypeError, ValueError):
        raise CodecError("malformed", "actions are not a structure of arrays") from None
    if len(actions) != len(spec.actions):
        raise CodecError("wrong_shape", f"{len(actions)} action leaves; expected {len(spec.actions)}")
    for i, (leaf, (shape, kinds)) in enumerate(zip(actions, spec.actions, strict=True)):
        _check_column(f"actions[{i}]", leaf, steps, shape, kinds)
    outputs = e["extra_model_outputs"]
    if set(outputs) - set(spec.extra_model_outputs) or "action_logp" not in outputs:
        raise CodecError(
            "wrong_shape", f"model outputs {sorted(map(str, outputs))}; allowed: {sorted(spec.extra_model_outputs)}"
        )
    for key, value in outputs.items():
        _check_column(key, value, steps, *spec.extra_model_outputs[key])
    return n_obs


def decode_episodes(
    payload: bytes, max_bytes: int = DEFAULT_MAX_BYTES, spec: EpisodeSpec | None = None
) -> tuple[dict[str, Any], list]:
    """``(header, episodes)``: the message's ``weights_version``/``source`` and ``SingleAgentEpisode`` objects.

    With ``spec`` every column's dtype, shape and finiteness is checked, so that nothing a sender
    writes can fail later in the learner; any failure is a :class:`CodecError`.
    """
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    message = unpack(payload, TRAJECTORIES, max_bytes)
    if not isinstance(message.get("episodes"), list):
        raise CodecError("malformed", "trajectories message without an episode list")
    if type(message.get("weights_version")) is not int or not isinstance(message.get("source"), str):
        raise CodecError("malformed", "trajectories message without an int weights_version and a str source")
    episodes = []
    for e in message["episodes"]:
        n_obs = _check_episode(e, spec)
        lookback = e["lookback"]

        def buf(data: Any, lb: int = lookback) -> dict[str, Any]:
            return {"data": data, "lookback": lb, "finalized": True, "space": None}

        state = {
            "id_": e["id"],
            "agent_id": None,
            "module_id": None,
            "multi_agent_episode_id": None,
            "observations": buf(e["observations"]),
            "actions": buf(e["actions"]),
            "rewards": buf(e["rewards"]),
            "infos": {"data": [{} for _ in range(n_obs)], "lookback": lookback, "finalized": False, "space": None},
            "extra_model_outputs": {k: buf(v) for k, v in e["extra_model_outputs"].items()} or None,
            "is_terminated": bool(e.get("terminated")),
            "is_truncated": bool(e.get("truncated")),
            "t_started": e["t_started"],
            "t": e["t_started"] + n_obs - 1 - lookback,
            "_observation_space": None,
            "_action_space": None,
            "_start_time": None,
            "_last_step_time": None,
            "custom_data": {},
        }
        try:
            episodes.append(SingleAgentEpisode.from_state(state))
        except Exception as err:  # RLlib's reconstruction raises several types on inconsistent input
            raise CodecError("malformed", f"episode not rebuilt ({type(err).__name__})") from None
    return {"weights_version": message["weights_version"], "source": message["source"][:256]}, episodes


# --- weights --------------------------------------------------------------------------------------
def encode_weights(version: int, module_state: dict[str, Any], connectors: dict[str, Any], experiment: dict) -> bytes:
    module = {k: np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v) for k, v in module_state.items()}
    return pack(
        WEIGHTS, {"weights_version": int(version), "module": module, "connectors": connectors, "experiment": experiment}
    )


def decode_weights(payload: bytes, max_bytes: int = DEFAULT_MAX_BYTES) -> dict[str, Any]:
    """The weights message with its ``connectors`` in RLlib's state format, rebuilt from plain arrays
    (``algorithms.transport.connector_state``) and its ``experiment`` section checked."""
    from algorithms.transport.connector_state import from_wire
    from algorithms.transport.runner_spec import check_runner_spec

    message = unpack(payload, WEIGHTS, max_bytes)
    for key in ("weights_version", "module", "connectors", "experiment"):
        if key not in message:
            raise CodecError("malformed", f"weights message without {key!r}")
    if type(message["weights_version"]) is not int or not isinstance(message["connectors"], dict):
        raise CodecError("malformed", "weights message with a bad weights_version or connectors")
    module = message["module"]
    if not (isinstance(module, dict) and all(isinstance(v, np.ndarray) for v in module.values())):
        raise CodecError("malformed", "module weights must be a map of arrays")
    if not all(np.isfinite(v).all() for v in module.values() if v.dtype.kind == "f"):
        raise CodecError("non_finite", "module weights hold NaN or inf")
    try:
        check_runner_spec(message["experiment"])
        message["connectors"] = from_wire(message["connectors"])
    except ValueError as err:
        raise CodecError("malformed", str(err)) from None
    return message
