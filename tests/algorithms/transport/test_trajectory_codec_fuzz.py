"""The Redis wire format under attack: thousands of seeded mutations of real payloads, deep nesting and
expanding payloads. Every outcome is a decoded message or a ``CodecError`` with a known reason: never
another exception, a crash, or gigabytes of memory."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import tracemalloc
from collections import Counter

import msgpack
import numpy as np
import pytest
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

from algorithms.transport.runner_spec import runner_spec
from algorithms.transport.trajectory_codec import (
    TRAJECTORIES,
    CodecError,
    EpisodeSpec,
    decode_episodes,
    decode_weights,
    encode_episodes,
    encode_weights,
    pack,
    unpack,
)
from app.experiment import Experiment

REASONS = {"malformed", "wrong_version", "oversized", "too_deep", "too_large", "wrong_shape", "non_finite"}
TINY = {"actor_hiddens": [8], "critic_hiddens": [8]}


@pytest.fixture(scope="module")
def real(request) -> dict:
    """Real trajectory payloads of a discrete and a continuous env, their specs, and a weights payload."""
    out = {}
    for env, overrides in (("CartPole-v1", {}), ("Pendulum-v1", {})):
        config = Experiment(env=env, overrides={**overrides, "model": TINY}).build_config()
        config.env_runners(num_envs_per_env_runner=2, rollout_fragment_length=16).debugging(seed=0)
        runner = SingleAgentEnvRunner(config=config)
        try:
            runner.sample()
            episodes = runner.sample()
            spec = EpisodeSpec.from_spaces(*runner.get_spaces()[DEFAULT_MODULE_ID])
            module = runner.module.get_state()
            experiment = runner_spec(config)
        finally:
            runner.stop()
        out[env] = (encode_episodes(episodes, 3, "env_runner_1"), spec)
    out["weights"] = encode_weights(3, module, {"filter": {"shape": (3,)}}, experiment)
    return out


def _decode(payload: bytes, spec: EpisodeSpec) -> str:
    """'ok' or the rejection reason; any other exception fails the test."""
    try:
        _, episodes = decode_episodes(payload, max_bytes=1_000_000, spec=spec)
    except CodecError as err:
        assert err.reason in REASONS, err
        return err.reason
    for episode in episodes:  # what is accepted is usable
        len(episode), episode.get_observations(slice(None)), episode.get_extra_model_outputs("action_logp")
    return "ok"


def _byte_mutation(rng: np.random.Generator, payload: bytes, other: bytes) -> bytes:
    data = bytearray(payload)
    kind = rng.integers(5)
    if kind == 0:  # bit flips
        for _ in range(rng.integers(1, 9)):
            i = rng.integers(len(data))
            data[i] ^= 1 << int(rng.integers(8))
    elif kind == 1:  # truncation
        data = data[: rng.integers(len(data))]
    elif kind == 2:  # splice with another payload
        data = data[: rng.integers(len(data))] + other[rng.integers(len(other)) :]
    elif kind == 3:  # an inflated container, string or binary header
        header = bytes([int(rng.choice([0xDC, 0xDD, 0xDE, 0xDF, 0xC6, 0xDB, 0xC9]))]) + b"\xff" * 4
        i = rng.integers(len(data))
        data = data[:i] + header + data[i:]
    else:  # random bytes overwritten
        i = rng.integers(len(data))
        data[i : i + 8] = rng.integers(256, size=8, dtype=np.uint8).tobytes()
    return bytes(data)


def _field_mutation(rng: np.random.Generator, payload: bytes) -> bytes:
    """Decode, change one field of one episode the way a buggy or hostile sender would, re-encode."""
    message = unpack(payload, TRAJECTORIES)
    episode = message["episodes"][rng.integers(len(message["episodes"]))]
    key = str(rng.choice(["observations", "actions", "rewards", "extra_model_outputs", "lookback", "id", "t_started"]))
    value = episode[key]
    if isinstance(value, dict):  # extra_model_outputs
        inner = str(rng.choice(sorted(value)))
        value[inner] = _array_mutation(rng, value[inner]) if rng.random() < 0.8 else "x"
        if rng.random() < 0.2:
            value["injected"] = np.zeros(3)
    elif isinstance(value, np.ndarray):
        episode[key] = _array_mutation(rng, value)
    else:
        episode[key] = [None, -1, 10**6, "x", -(2**63), 1.5, [1, 2], {"a": 1}][rng.integers(8)]
    if rng.random() < 0.15:
        del episode[str(rng.choice(sorted(episode)))]
    if rng.random() < 0.05:
        message["weights_version"] = "seven"
    body = {k: v for k, v in message.items() if k not in ("schema", "version")}
    return pack(TRAJECTORIES, body)


def _array_mutation(rng: np.random.Generator, a: np.ndarray) -> np.ndarray:
    kind = rng.integers(6)
    if kind == 0 and a.dtype.kind == "f" and a.size:
        a = a.copy()
        a.flat[rng.integers(a.size)] = [np.nan, np.inf, -np.inf][rng.integers(3)]
        return a
    if kind == 1:
        return a.astype([np.int64, np.uint8, np.bool_, np.float16, np.float64][rng.integers(5)])
    if kind == 2:
        return a.reshape(-1)[:-1] if a.size else np.zeros(1)
    if kind == 3:
        return np.concatenate([a, a[:1]]) if a.ndim else np.zeros(2)
    if kind == 4:
        return a[..., None]
    return np.zeros((0, *a.shape[1:]), a.dtype)


def test_thousands_of_mutations_are_decoded_or_rejected_by_reason(real):
    rng = np.random.default_rng(0)
    outcomes: Counter[str] = Counter()
    envs = ["CartPole-v1", "Pendulum-v1"]
    for i in range(4000):
        payload, spec = real[envs[i % 2]]
        other = real[envs[(i + 1) % 2]][0]
        mutated = _byte_mutation(rng, payload, other) if i % 2 == 0 else _field_mutation(rng, payload)
        outcomes[_decode(mutated, spec)] += 1
        # a payload for one env decoded against the other env's spec
        if i % 50 == 0:
            outcomes[_decode(other, spec)] += 1
    # each kind of rejection is exercised, and an honest payload still decodes
    assert {"ok", "malformed", "wrong_shape", "non_finite"} <= set(outcomes), outcomes
    assert _decode(real["CartPole-v1"][0], real["CartPole-v1"][1]) == "ok"


def test_mutated_weights_messages_are_decoded_or_rejected(real):
    rng = np.random.default_rng(1)
    for _ in range(1000):
        try:
            decode_weights(_byte_mutation(rng, real["weights"], real["CartPole-v1"][0]), max_bytes=1_000_000)
        except CodecError as err:
            assert err.reason in REASONS


def _nested_tuples(depth: int) -> bytes:
    data = msgpack.packb([])
    for _ in range(depth):
        data = msgpack.packb([msgpack.ExtType(2, data)])
    return msgpack.packb({"schema": TRAJECTORIES, "version": 1, "episodes": msgpack.ExtType(2, data)})


def test_deeply_nested_tuples_are_rejected_without_a_crash(tmp_path):
    """Each tuple extension recursed into the decoder: tens of thousands of levels overflowed the C stack
    (a segmentation fault of the learner). Run in a subprocess, where a crash shows as its exit code."""
    payload = tmp_path / "deep.msgpack"
    payload.write_bytes(_nested_tuples(50_000))
    code = textwrap.dedent(
        f"""
        from pathlib import Path
        from algorithms.transport.trajectory_codec import CodecError, decode_episodes
        try:
            decode_episodes(Path({str(payload)!r}).read_bytes())
        except CodecError as err:
            print(err.reason)
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "too_deep"


def test_a_payload_of_empty_containers_cannot_expand():
    """Four million empty lists in 4 MB (40 arrays of 100,000) would decode to ~300 MB of Python lists."""
    chunk = b"\xdd" + (100_000).to_bytes(4, "big")
    inner = (chunk + b"\x90" * 100_000) * 40
    header = msgpack.packb({"schema": TRAJECTORIES, "version": 1})[1:]  # the map's two entries, no map header
    payload = b"\x83" + header + msgpack.packb("episodes") + b"\xdc" + (40).to_bytes(2, "big") + inner
    tracemalloc.start()
    try:
        with pytest.raises(CodecError) as err:
            decode_episodes(payload, max_bytes=8 * 2**20)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert err.value.reason == "too_large"
    assert peak < 40 * 2**20, peak
