"""``drover export``: a checkpoint's actor as one ONNX or TorchScript file plus a JSON sidecar.

The file holds ``app.policy.graph.PolicyGraph``: raw env observation in, env action out (flattening,
the frozen observation filter and the action post-processing inside). The sidecar
(``FILE.json``, schema ``drover.policy`` v1) holds what a user of the file needs without Drover: the
observation and action spaces, the graph's input and output names, dtypes and shapes, the noise layout
of a stochastic export, the env id and settings, the source checkpoint, its weights version and the
training figures of the run (from ``result.json`` beside the checkpoints, when there).
"""

from __future__ import annotations

import csv
import datetime
import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

from app.checkpoints import warn_if_untrusted
from app.experiment import EXPERIMENT_FILE, UsageError
from app.policy.graph import ObsFilter, PolicyGraph, input_dtype, leaf_paths, leaf_size, space_to_json

FORMATS = ("onnx", "torchscript")
SHIPPED_POLICY = "policy.onnx"  # the exported policy of a model directory (models/NAME/)
SCHEMA, VERSION = "drover.policy", 1
OPSET = 18


@dataclass
class CheckpointPolicy:
    """A checkpoint's RLModule and env-runner connectors, loaded without a cluster."""

    module: Any
    env_to_module: Any
    module_to_env: Any
    experiment: dict[str, Any]
    path: Path


def check_checkpoint(path: Path) -> dict[str, Any]:
    """The experiment a checkpoint belongs to; UsageError (one line) if ``path`` is not one of ours."""
    if not (path / "rllib_checkpoint.json").exists():
        raise UsageError(f"--checkpoint {str(path)!r}: not an RLlib checkpoint directory (no rllib_checkpoint.json)")
    if not (path / EXPERIMENT_FILE).exists():
        raise UsageError(f"--checkpoint {str(path)!r}: no {EXPERIMENT_FILE} (was it written by drover train?)")
    try:
        experiment = json.loads((path / EXPERIMENT_FILE).read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"--checkpoint {str(path)!r}: unreadable {EXPERIMENT_FILE} ({err})") from None
    if not isinstance(experiment, dict) or not isinstance(experiment.get("env"), str):
        raise UsageError(f"--checkpoint {str(path)!r}: {EXPERIMENT_FILE} names no env")
    warn_if_untrusted(path)
    return experiment


def load_checkpoint(path: Path) -> CheckpointPolicy:
    """RLlib's "policy inference with connectors" recipe: RLModule and both connector pipelines."""
    from ray.rllib.connectors.env_to_module import EnvToModulePipeline
    from ray.rllib.connectors.module_to_env import ModuleToEnvPipeline
    from ray.rllib.core import (
        COMPONENT_ENV_RUNNER,
        COMPONENT_ENV_TO_MODULE_CONNECTOR,
        COMPONENT_LEARNER,
        COMPONENT_LEARNER_GROUP,
        COMPONENT_MODULE_TO_ENV_CONNECTOR,
        COMPONENT_RL_MODULE,
        DEFAULT_MODULE_ID,
    )
    from ray.rllib.core.rl_module.rl_module import RLModule
    from ray.rllib.core.rl_module.torch.torch_rl_module import TorchRLModule

    import envs  # noqa: F401  (registers Spider-v0 / Driving-v0)
    from envs.user_envs import ensure_registered

    path = path.resolve()  # RLlib reads relative paths as URIs
    experiment = check_checkpoint(path)
    ensure_registered(experiment["env"], experiment.get("env_modules", []))
    runner_dir = path / COMPONENT_ENV_RUNNER
    module_dir = path / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER / COMPONENT_RL_MODULE / DEFAULT_MODULE_ID
    try:
        env_to_module = EnvToModulePipeline.from_checkpoint(runner_dir / COMPONENT_ENV_TO_MODULE_CONNECTOR)
        module_to_env = ModuleToEnvPipeline.from_checkpoint(runner_dir / COMPONENT_MODULE_TO_ENV_CONNECTOR)
        module = cast(TorchRLModule, RLModule.from_checkpoint(module_dir))
    except Exception as err:  # missing or corrupt component files: RLlib raises many kinds
        first = (str(err).strip().splitlines() or [""])[0][:200]
        raise UsageError(f"--checkpoint {str(path)!r}: cannot be loaded ({type(err).__name__}: {first})") from None
    module.eval()
    return CheckpointPolicy(module, env_to_module, module_to_env, experiment, path)


def observation_filter(env_to_module: Any) -> ObsFilter | None:
    """The frozen statistics of the pipeline's mean/std observation filter, if it has one."""
    from algorithms.sampling.observation_filter import BatchMeanStdFilter

    for piece in getattr(env_to_module, "connectors", []):
        if isinstance(piece, BatchMeanStdFilter):
            filt = piece.single_filter()
            if filt is None:
                raise ValueError("the observation filter has per-key statistics; export supports one flat filter")
            stats = filt.running_stats
            return ObsFilter(np.asarray(stats.mean), np.asarray(stats.std), filt.clip, filt.demean, filt.destd)
    return None


def action_handling(module_to_env: Any) -> tuple[bool, bool]:
    """``(normalize_actions, clip_actions)`` of the module-to-env pipeline (RLlib's defaults: True, False)."""
    for piece in getattr(module_to_env, "connectors", []):
        if hasattr(piece, "normalize_actions") and hasattr(piece, "clip_actions"):
            return bool(piece.normalize_actions), bool(piece.clip_actions)
    return True, False


def env_spaces(experiment: dict[str, Any]) -> tuple[gym.Space, gym.Space]:
    """The raw observation and action spaces of the experiment's env."""
    from envs.user_envs import ensure_registered, make

    ensure_registered(experiment["env"], experiment.get("env_modules", []))
    env = make(experiment["env"], **experiment.get("env_config", {}))
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def build_graph(policy: CheckpointPolicy, deterministic: bool = True) -> PolicyGraph:
    observation_space, action_space = env_spaces(policy.experiment)
    normalize_actions, clip_actions = action_handling(policy.module_to_env)
    module = policy.module
    return PolicyGraph(
        module.actor,
        getattr(module, "log_std", None),
        observation_space,
        action_space,
        observation_filter(policy.env_to_module),
        deterministic=deterministic,
        normalize_actions=normalize_actions,
        clip_actions=clip_actions,
    )


def _tensor_info(name: str, dtype: Any, shape: list[Any]) -> dict[str, Any]:
    return {"name": name, "dtype": str(np.dtype(dtype)), "shape": shape}


def sidecar(graph: PolicyGraph, fmt: str, file: Path, experiment: dict[str, Any], checkpoint: Path | None) -> dict:
    """The ``drover.policy`` v1 description of an exported file."""
    import torch

    observation_space, action_space = env_spaces(experiment)
    inputs = [
        _tensor_info(f"obs{suffix}", input_dtype(space), ["batch", *(space.shape or ())])
        for suffix, space in leaf_paths(observation_space)
    ]
    if not graph.deterministic:
        inputs.append(_tensor_info("noise", np.float32, ["batch", graph.noise_size]))
    with torch.no_grad():
        example = graph(*graph.example_inputs(1))
    outputs = [
        _tensor_info(name, value.numpy().dtype, ["batch", *value.shape[1:]])
        for name, value in zip(graph.output_names, example, strict=True)
    ]
    noise = [
        {
            "leaf": f"action{suffix}",
            "kind": "gaussian" if isinstance(space, gym.spaces.Box) else "gumbel_uniform",
            "size": leaf_size(space),
        }
        for suffix, space in leaf_paths(action_space)
    ]
    return {
        "schema": SCHEMA,
        "version": VERSION,
        "format": fmt,
        "file": file.name,
        "sha256": hashlib.sha256(file.read_bytes()).hexdigest(),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "env": experiment["env"],
        "env_config": experiment.get("env_config", {}),
        "observation_space": space_to_json(observation_space),
        "action_space": space_to_json(action_space),
        "inputs": inputs,
        "outputs": outputs,
        "deterministic": graph.deterministic,
        "noise": None if graph.deterministic else noise,
        "normalize_observations": graph.obs_filter is not None,
        "normalize_actions": graph.normalize_actions,
        "clip_actions": graph.clip_actions,
        "weights_seq_no": _weights_seq_no(checkpoint) if checkpoint is not None else None,
        "checkpoint": str(checkpoint) if checkpoint is not None else None,
        "averaged_from": experiment.get("averaged_from"),
        "training": training_figures(checkpoint, experiment) if checkpoint is not None else None,
    }


def _weights_seq_no(checkpoint: Path) -> int | None:
    """The learner's weights version at the checkpoint (what samples of this policy are tagged with), from
    the learner state RLlib checkpoints (a pickle: only load checkpoints you wrote)."""
    import pickle

    state_file = checkpoint / "learner_group" / "learner" / "state.pkl"
    if not state_file.exists():
        return None
    value = pickle.loads(state_file.read_bytes()).get("weights_seq_no")
    return int(value) if value is not None else None


def training_figures(checkpoint: Path, experiment: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """The run's figures at this checkpoint: for ``OUTPUT/checkpoints/iter_N`` the row of iteration N in
    ``OUTPUT/progress.csv``, otherwise (``final``, ``best``) the run's summary ``OUTPUT/result.json``; for
    a ``drover average`` checkpoint, those of the latest checkpoint it averages."""
    sources = (experiment or {}).get("averaged_from")
    if sources:
        found = [f for f in (training_figures(Path(p)) for p in sources) if f and "env_steps" in f]
        return max(found, key=lambda f: f["env_steps"]) if found else None
    run = checkpoint.parent.parent
    keys = ("env_steps", "wall_s", "episode_return_mean", "best_episode_return_mean", "iterations")
    iteration = checkpoint.name.removeprefix("iter_")
    if iteration.isdigit() and (run / "progress.csv").exists():
        with (run / "progress.csv").open() as f:
            row = next((r for r in csv.DictReader(f) if r.get("iteration") == str(int(iteration))), None)
        if row is not None:
            figures: dict[str, Any] = {k: float(row[k]) for k in keys[:4] if row.get(k) not in (None, "", "nan")}
            return {**figures, "env_steps": int(figures["env_steps"]), "iterations": int(iteration)}
    if not (run / "result.json").exists():
        return None
    summary = json.loads((run / "result.json").read_text())
    return {k: summary[k] for k in keys if k in summary}


def write_graph(graph: PolicyGraph, fmt: str, out: Path) -> None:
    """Trace ``graph`` to ``out`` as ONNX (opset ``OPSET``, dynamic batch axis) or TorchScript."""
    import torch

    out.parent.mkdir(parents=True, exist_ok=True)
    example = graph.example_inputs(2)
    # The exporter warns about every torchvision op it cannot register; torchvision is not used here.
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    with torch.no_grad():
        if fmt == "onnx":
            batch = torch.export.Dim("batch", min=1)
            torch.onnx.export(
                graph,
                example,
                str(out),
                input_names=graph.input_names,
                output_names=graph.output_names,
                dynamic_shapes=(tuple({0: batch} for _ in example),),  # forward(*inputs): one varargs tuple
                opset_version=OPSET,
                dynamo=True,
                external_data=False,
                verbose=False,
            )
            _strip_node_metadata(out)
        else:
            torch.jit.trace(graph, example, check_trace=False).save(str(out))


def _strip_node_metadata(path: Path) -> None:
    """Drop the exporter's per-node debug metadata (``pkg.torch.onnx.stack_trace`` and the like): it holds
    the absolute source paths of the exporting machine, which a shipped file must not carry."""
    import onnx

    model = onnx.load(str(path))
    graphs = [model.graph]
    while graphs:
        graph = graphs.pop()
        for node in graph.node:
            del node.metadata_props[:]
            graphs += [a.g for a in node.attribute if a.type == onnx.AttributeProto.GRAPH]
            graphs += [g for a in node.attribute if a.type == onnx.AttributeProto.GRAPHS for g in a.graphs]
    for function in model.functions:
        for node in function.node:
            del node.metadata_props[:]
    onnx.save(model, str(path))


def export_policy(
    checkpoint: Path, fmt: str, out: Path, deterministic: bool = True, env_overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write ``out`` and its sidecar ``out.json``; returns the sidecar. ``env_overrides``: env settings the
    policy ships with on top of its training's (one that changes the env's spaces is refused)."""
    if fmt not in FORMATS:
        raise UsageError(f"--format {fmt!r}; allowed values: {', '.join(FORMATS)}")
    policy = load_checkpoint(checkpoint)
    experiment = policy.experiment
    if env_overrides:
        experiment = {**experiment, "env_config": {**experiment.get("env_config", {}), **env_overrides}}
        trained, shipped = env_spaces(policy.experiment), env_spaces(experiment)
        if [space_to_json(s) for s in trained] != [space_to_json(s) for s in shipped]:
            keys = ", ".join(env_overrides)
            raise UsageError(f"--set {keys}: changes the env's spaces, which the policy cannot take")
    graph = build_graph(policy, deterministic).eval()
    write_graph(graph, fmt, out)
    spec = sidecar(graph, fmt, out, experiment, policy.path)
    sidecar_path(out).write_text(json.dumps(spec, indent=2))
    return spec


def shipped_policy(path: Path) -> Path | None:
    """``path/policy.onnx`` when ``path`` is a model directory (an exported policy and its sidecar, no
    RLlib checkpoint: what ``models/`` ships, without pickles), else None."""
    file = path / SHIPPED_POLICY
    if (path / "rllib_checkpoint.json").exists() or not (file.is_file() and sidecar_path(file).is_file()):
        return None
    return file


def sidecar_path(file: Path) -> Path:
    return file.with_name(file.name + ".json")
