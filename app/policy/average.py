"""``drover average``: one checkpoint whose policy is the mean of several checkpoints' weights.

Stochastic weight averaging (Izmailov et al. 2018, "Averaging weights leads to wider optima and better
generalization", eq. 2) over checkpoints ``θ_1 … θ_K`` of one run::

    θ̄ = (1/K) Σ_k θ_k

Checkpoints late in a run sit around one basin, and their mean tends to lie nearer its centre than any
of them. The critic's last layer predicts PopArt-normalised values (``algorithms/ops/popart.py``), so
before the mean each checkpoint's head is moved to the common statistics ``μ̄ = (1/K) Σ μ_k``,
``σ̄ = (1/K) Σ σ_k``, preserving its outputs: ``W' = W σ_k / σ̄``, ``b' = (σ_k b + μ_k − μ̄) / σ̄``.

Everything else (the observation filter's statistics, the optimizer, the step counters) is the first
checkpoint's: the new checkpoint evaluates, exports and serves like any other, and a ``--resume`` from
it starts from the mean weights with the first checkpoint's optimizer moments.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from app.checkpoints import record_written
from app.experiment import EXPERIMENT_FILE, UsageError
from app.policy.export import check_checkpoint

MODULE_DIR = Path("learner_group", "learner", "rl_module", "default_policy")
SAME = ("env", "env_config", "model")  # what checkpoints must share to be averaged


def check_averageable(paths: list[Path], out: Path) -> list[dict[str, Any]]:
    """The checkpoints' experiments; UsageError (one line) unless there are ≥ 2 of one env, env settings and
    model, and ``out`` does not exist yet."""
    if len(paths) < 2:
        raise UsageError(f"--checkpoint: {len(paths)} given; allowed values: two or more checkpoint directories")
    if out.exists():
        raise UsageError(f"--out {str(out)!r}: exists; allowed values: a path that does not exist yet")
    experiments = [check_checkpoint(p) for p in paths]
    for path, experiment in zip(paths[1:], experiments[1:], strict=True):
        for key in SAME:
            if experiment.get(key) != experiments[0].get(key):
                raise UsageError(
                    f"--checkpoint {str(path)!r}: {key} = {experiment.get(key)!r}, "
                    f"{experiments[0].get(key)!r} in {str(paths[0])!r}; allowed: checkpoints of one env, env "
                    "settings and model"
                )
    return experiments


def average_checkpoints(paths: list[Path], out: Path) -> Path:
    """Write at ``out`` a copy of ``paths[0]`` with the RLModule weights averaged over ``paths`` (checked
    first, by :func:`check_averageable`, before torch and RLlib are imported)."""
    paths = [p.resolve() for p in paths]
    experiments = check_averageable(paths, out)

    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    import envs  # noqa: F401  (registers Spider-v0 / Driving-v0)
    from envs.user_envs import ensure_registered

    ensure_registered(experiments[0]["env"], experiments[0].get("env_modules", []))
    modules: list[Any] = [RLModule.from_checkpoint(p / MODULE_DIR) for p in paths]  # VTracePPO's torch modules
    with torch.no_grad():
        if all(hasattr(m, "value_mean") for m in modules):
            mean = torch.stack([m.value_mean for m in modules]).mean()
            std = torch.stack([m.value_std for m in modules]).mean()
            for m in modules:
                head = m.value_head
                head.weight.mul_(m.value_std / std)
                head.bias.mul_(m.value_std).add_(m.value_mean - mean).div_(std)
                m.value_mean.copy_(mean)
                m.value_std.copy_(std)
        states = [m.state_dict() for m in modules]
        if any(s.keys() != states[0].keys() for s in states):
            raise UsageError("--checkpoint: the modules hold different parameters; allowed: checkpoints of one run")
        averaged = {
            k: torch.stack([s[k].to(torch.float64) for s in states]).mean(0).to(v.dtype) for k, v in states[0].items()
        }
    modules[0].load_state_dict(averaged)

    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.name}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(paths[0], partial)
    shutil.rmtree(partial / MODULE_DIR)
    modules[0].save_to_path(str(partial / MODULE_DIR))
    experiment = dict(experiments[0], averaged_from=[str(p) for p in paths])
    (partial / EXPERIMENT_FILE).write_text(json.dumps(experiment, indent=2, default=str))
    partial.rename(out)
    record_written(out)
    return out
