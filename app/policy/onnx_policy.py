"""Run an exported ``drover.policy`` ONNX file with onnxruntime alone (numpy, json, onnxruntime: no Ray,
RLlib or torch), checking every observation against the sidecar first.

    policy = OnnxPolicy("policy.onnx")
    actions = policy.act([obs])            # a list of raw env observations → a list of env actions
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

SCHEMA, VERSION = "drover.policy", 1


class BadObservation(ValueError):
    """An observation that does not match the exported policy's inputs (one line, names the field)."""


def _leaf_names(description: dict[str, Any], prefix: str = "") -> list[str]:
    """Leaf suffixes of a sidecar space description, in the graph's input order (dict keys sorted)."""
    if description["type"] == "Dict":
        return [
            n for k in sorted(description["spaces"]) for n in _leaf_names(description["spaces"][k], f"{prefix}.{k}")
        ]
    if description["type"] == "Tuple":
        return [n for i, s in enumerate(description["spaces"]) for n in _leaf_names(s, f"{prefix}.{i}")]
    return [prefix]


def _get(obs: Any, suffix: str) -> Any:
    for key in suffix.split(".")[1:]:
        if isinstance(obs, dict):
            if key not in obs:
                raise BadObservation(f"observation: missing key {key!r}")
            obs = obs[key]
        elif isinstance(obs, (list, tuple)):
            if not (key.isdigit() and int(key) < len(obs)):
                raise BadObservation(f"observation: tuple without element {key}")
            obs = obs[int(key)]
        else:
            raise BadObservation(f"observation: expected a dict or list at {key!r}, got {type(obs).__name__}")
    return obs


class OnnxPolicy:
    """An exported policy and its sidecar; ``act`` takes raw env observations, returns env actions."""

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        sidecar = self.path.with_name(self.path.name + ".json")
        if not sidecar.exists():
            raise FileNotFoundError(f"{self.path}: no sidecar {sidecar.name} (written by drover export)")
        self.spec: dict[str, Any] = json.loads(sidecar.read_text())
        if self.spec.get("schema") != SCHEMA or self.spec.get("version") != VERSION:
            raise ValueError(
                f"{sidecar}: schema {self.spec.get('schema')!r} v{self.spec.get('version')!r}; "
                f"supported: {SCHEMA} v{VERSION}"
            )
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        self.inputs = {i["name"]: i for i in self.spec["inputs"]}
        self.obs_suffixes = _leaf_names(self.spec["observation_space"])
        self.action_suffixes = _leaf_names(self.spec["action_space"])
        self.deterministic = bool(self.spec["deterministic"])
        self.noise_size = 0 if self.deterministic else int(self.inputs["noise"]["shape"][1])

    # --- checking and batching ------------------------------------------------------------------------
    def batch_inputs(self, observations: list[Any]) -> dict[str, np.ndarray]:
        """The graph's observation inputs for a list of raw observations; BadObservation if one does not fit."""
        if not isinstance(observations, list) or not observations:
            raise BadObservation("observations: expected a non-empty list")
        feeds = {}
        for suffix in self.obs_suffixes:
            info = self.inputs[f"obs{suffix}"]
            field = f"obs{suffix}"
            try:
                array = np.asarray([_get(o, suffix) for o in observations])
            except (ValueError, TypeError) as err:
                raise BadObservation(f"{field}: not an array of numbers ({err})") from None
            shape = tuple(info["shape"][1:])
            if array.shape[1:] != shape:
                raise BadObservation(f"{field}: shape {list(array.shape[1:])} per observation; expected {list(shape)}")
            if array.dtype.kind not in "biuf":
                raise BadObservation(f"{field}: dtype {array.dtype}; expected numbers ({info['dtype']})")
            if array.dtype.kind == "f" and not np.isfinite(array).all():
                raise BadObservation(f"{field}: non-finite number")
            dtype = np.dtype(info["dtype"])
            if dtype.kind in "iu" and array.dtype.kind == "f":
                if not np.all(array == np.round(array)):
                    raise BadObservation(f"{field}: expected integers ({dtype})")
            if dtype.kind in "iu":
                limits = np.iinfo(dtype)
                if array.size and (array.min() < limits.min or array.max() > limits.max):
                    raise BadObservation(f"{field}: value out of range for {dtype}")
            feeds[field] = array.astype(dtype)
        return feeds

    # --- running ----------------------------------------------------------------------------------------
    def run(
        self, feeds: dict[str, np.ndarray], rng: np.random.Generator | None = None, deterministic: bool = False
    ) -> dict[str, np.ndarray]:
        """Every graph output for ``feeds``. A stochastic export draws its noise from ``rng``, or with
        ``deterministic`` takes the mean / most likely action (ε = 0; equal u for every category)."""
        if not self.deterministic:
            batch = len(next(iter(feeds.values())))
            if deterministic:
                noise = np.concatenate(
                    [
                        np.zeros((batch, leaf["size"]))
                        if leaf["kind"] == "gaussian"
                        else np.full((batch, leaf["size"]), 0.5)
                        for leaf in self.spec["noise"]
                    ],
                    1,
                )
            else:
                noise = self.noise(batch, rng or np.random.default_rng())
            feeds = {**feeds, "noise": noise.astype(np.float32)}
        names = [o["name"] for o in self.spec["outputs"]]
        return dict(zip(names, self.session.run(names, feeds), strict=True))

    def noise(self, batch: int, rng: np.random.Generator) -> np.ndarray:
        """The ``noise`` input: standard normal for Gaussian leaves, uniform (0, 1) for categorical ones."""
        parts = [
            rng.standard_normal((batch, leaf["size"]))
            if leaf["kind"] == "gaussian"
            else rng.random((batch, leaf["size"]))
            for leaf in self.spec["noise"]
        ]
        return np.concatenate(parts, axis=1).astype(np.float32)

    def actions(self, outputs: dict[str, np.ndarray]) -> list[Any]:
        """Per observation, the env action (a dict / tuple for structured action spaces)."""
        batch = len(outputs["action_logp"])
        if self.action_suffixes == [""]:
            return list(outputs["action"])
        return [self.structure({s: outputs[f"action{s}"][i] for s in self.action_suffixes}) for i in range(batch)]

    def structure(self, leaves: dict[str, Any]) -> Any:
        def build(description: dict[str, Any], prefix: str) -> Any:
            if description["type"] == "Dict":
                return {k: build(s, f"{prefix}.{k}") for k, s in description["spaces"].items()}
            if description["type"] == "Tuple":
                return tuple(build(s, f"{prefix}.{i}") for i, s in enumerate(description["spaces"]))
            return leaves[prefix]

        return build(self.spec["action_space"], "")

    def act(
        self, observations: list[Any], rng: np.random.Generator | None = None, deterministic: bool = False
    ) -> list[Any]:
        """Raw env observations → env actions."""
        return self.actions(self.run(self.batch_inputs(observations), rng, deterministic))


def to_json(value: Any) -> Any:
    """An action (numpy arrays, scalars, dicts, tuples) as plain JSON values."""
    if isinstance(value, dict):
        return {k: to_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError("non-finite action")
    return value
