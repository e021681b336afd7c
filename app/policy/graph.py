"""The exported policy as one torch module: raw env observation in, env action out.

What the env runner's connectors and RLlib's action handling do, in the order they do it:

1. **Flatten** (Dict/Tuple observations, RLlib's ``FlattenObservations``): each leaf in ``tree.flatten``
   order (dict keys sorted); Box → ``[B, -1]`` as float, Discrete → one-hot, MultiDiscrete → one-hot per
   component, concatenated.
2. **Normalise** (a run with ``normalize_observations``, RLlib's ``MeanStdFilter``, statistics frozen at
   the checkpoint): ``x = clip((x − μ) / (σ + 1e-8), −c, c)``.
3. **Actor** (its CNNs first, for image observations) → per action leaf the Gaussian mean ``μ_θ(x)``
   (Box, with the learned ``log σ``) or the logits (Discrete; MultiDiscrete: one block per component).
4. **Action**: deterministic (the default): the mean / the most likely category. Stochastic: the graph
   takes a ``noise`` input (the caller owns the random numbers, so the graph stays a function):
   Box ``a = μ + σ ε`` with ``ε ~ N(0, 1)``; Discrete ``a = argmax(logits + g)``, ``g = −log(−log u)``
   with ``u ~ U(0, 1)`` (Gumbel-max: ``a ~ softmax(logits)``), per component for MultiDiscrete.
5. **To the env**: Box leaves unsquashed from ``[−1, 1]`` to ``[low, high]`` and clipped
   (``normalize_actions``, RLlib's default) or only clipped (``clip_actions``); Discrete leaves as they are.

Outputs, per action leaf ``L`` (``""`` for a single space, ``".key"`` / ``".0"`` inside Dict/Tuple):
``action{L}`` (what ``env.step`` takes), ``module_action{L}`` (the action in module space, as the
learner's episodes store it), and for the whole action: ``action_logp`` (``log π(a|s)`` of the taken
action: what V-trace needs as the behaviour log-probability), ``action_dist_inputs`` (RLlib's
distribution inputs) and ``observation`` (the flattened, normalised observation the learner trains on).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import tree
from torch import nn

SMALL_NUMBER = 1e-8  # RLlib's MeanStdFilter epsilon (ray.rllib.utils.numpy.SMALL_NUMBER)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def leaf_paths(space: gym.Space) -> list[tuple[str, gym.Space]]:
    """``[(suffix, leaf space)]`` in ``tree.flatten`` order (dict keys sorted), suffix ``""`` for a leaf."""
    if isinstance(space, gym.spaces.Dict):
        return [(f".{k}{s}", leaf) for k in sorted(space.spaces) for s, leaf in leaf_paths(space.spaces[k])]
    if isinstance(space, gym.spaces.Tuple):
        return [(f".{i}{s}", leaf) for i, sub in enumerate(space.spaces) for s, leaf in leaf_paths(sub)]
    return [("", space)]


def leaf_size(space: gym.Space) -> int:
    """Actor outputs (and noise numbers) of an action leaf: a Box's dimensions, a Discrete's categories,
    a MultiDiscrete's categories summed over its components."""
    if isinstance(space, gym.spaces.Box):
        return int(space.shape[0])
    if isinstance(space, gym.spaces.MultiDiscrete):
        return int(np.sum(space.nvec))
    assert isinstance(space, gym.spaces.Discrete), space
    return int(space.n)


def _categorical(logits: torch.Tensor, u: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(a, log π(a))``: the most likely category, or with ``u`` Gumbel-max ``argmax(logits − log(−log u))``."""
    scores = logits if u is None else logits - torch.log(-torch.log(u.clamp(1e-12, 1.0 - 1e-7)))
    action = torch.argmax(scores, dim=-1)
    logp = torch.gather(torch.log_softmax(logits, dim=-1), 1, action.unsqueeze(-1)).squeeze(-1)
    return action, logp


def input_dtype(space: gym.Space) -> np.dtype:
    """The dtype an observation leaf enters the graph with."""
    if isinstance(space, (gym.spaces.Discrete, gym.spaces.MultiDiscrete)):
        return np.dtype(np.int64)
    assert isinstance(space, gym.spaces.Box)
    return np.dtype(space.dtype) if np.dtype(space.dtype) in (np.uint8, np.float64) else np.dtype(np.float32)


@dataclass(frozen=True)
class ObsFilter:
    """Frozen ``MeanStdFilter`` statistics."""

    mean: np.ndarray
    std: np.ndarray
    clip: float | None
    demean: bool = True
    destd: bool = True


class PolicyGraph(nn.Module):
    """``forward(*observation_leaves[, noise])`` → ``(action leaves…, module actions…, action_logp,
    action_dist_inputs, observation)``; see the module docstring."""

    def __init__(
        self,
        actor: nn.Module,
        log_std: torch.Tensor | None,
        observation_space: gym.Space,
        action_space: gym.Space,
        obs_filter: ObsFilter | None,
        *,
        deterministic: bool = True,
        normalize_actions: bool = True,
        clip_actions: bool = False,
    ) -> None:
        super().__init__()
        self.actor = actor
        self.obs_leaves = leaf_paths(observation_space)
        self.act_leaves = leaf_paths(action_space)
        for _, leaf in self.act_leaves:
            if not isinstance(leaf, (gym.spaces.Box, gym.spaces.Discrete, gym.spaces.MultiDiscrete)):
                raise ValueError(
                    f"action space {leaf} not supported; allowed: Discrete, MultiDiscrete, 1-D Box, Dict/Tuple of those"
                )
        self.deterministic = deterministic
        self.normalize_actions = normalize_actions
        self.clip_actions = clip_actions
        n_gauss = sum(int(s.shape[0]) for _, s in self.act_leaves if isinstance(s, gym.spaces.Box))
        self.log_std: torch.Tensor
        self.obs_mean: torch.Tensor
        self.obs_std: torch.Tensor
        self.register_buffer("log_std", (log_std if log_std is not None else torch.zeros(0)).detach().clone())
        self.noise_size = sum(leaf_size(s) for _, s in self.act_leaves)
        assert self.log_std.numel() == n_gauss, (self.log_std.numel(), n_gauss)
        if obs_filter is not None:
            self.register_buffer("obs_mean", torch.as_tensor(obs_filter.mean, dtype=torch.float32).reshape(-1))
            self.register_buffer("obs_std", torch.as_tensor(obs_filter.std, dtype=torch.float32).reshape(-1))
        self.obs_filter = obs_filter
        self.bounded: list[bool] = []
        for i, (_, leaf) in enumerate(self.act_leaves):
            bounded = isinstance(leaf, gym.spaces.Box) and bool(
                np.all(leaf.bounded_below) and np.all(leaf.bounded_above)
            )
            self.bounded.append(bounded)
            if isinstance(leaf, gym.spaces.Box):
                self.register_buffer(f"low_{i}", torch.as_tensor(leaf.low, dtype=torch.float32))
                self.register_buffer(f"high_{i}", torch.as_tensor(leaf.high, dtype=torch.float32))

    # --- names --------------------------------------------------------------------------------------
    @property
    def input_names(self) -> list[str]:
        names = [f"obs{suffix}" for suffix, _ in self.obs_leaves]
        return names if self.deterministic else [*names, "noise"]

    @property
    def output_names(self) -> list[str]:
        actions = [f"action{suffix}" for suffix, _ in self.act_leaves]
        module_actions = [f"module_action{suffix}" for suffix, _ in self.act_leaves]
        return [*actions, *module_actions, "action_logp", "action_dist_inputs", "observation"]

    # --- the graph ----------------------------------------------------------------------------------
    def flatten(self, leaves: tuple[torch.Tensor, ...]) -> torch.Tensor:
        parts = []
        for x, (_, space) in zip(leaves, self.obs_leaves, strict=True):
            if isinstance(space, gym.spaces.Discrete):
                parts.append(nn.functional.one_hot(x.long() - int(space.start), int(space.n)).float())
            elif isinstance(space, gym.spaces.MultiDiscrete):
                nvec = [int(n) for n in np.asarray(space.nvec).reshape(-1)]
                flat = x.long().reshape(x.shape[0], -1)
                parts += [nn.functional.one_hot(flat[:, j], n).float() for j, n in enumerate(nvec)]
            else:
                parts.append(x.reshape(x.shape[0], -1).float())
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        f = self.obs_filter
        if f is None:
            return x
        if f.demean:
            x = x - self.obs_mean
        if f.destd:
            x = x / (self.obs_std + SMALL_NUMBER)
        if f.clip:
            x = torch.clamp(x, -f.clip, f.clip)
        return x

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        leaves = inputs[: len(self.obs_leaves)]
        noise = None if self.deterministic else inputs[len(self.obs_leaves)]
        obs = self.normalize(self.flatten(leaves))
        out = self.actor(obs)
        env_actions, module_actions, dist_inputs = [], [], []
        logp = torch.zeros(obs.shape[0], dtype=out.dtype)
        offset = std_offset = noise_offset = 0
        for i, (_, space) in enumerate(self.act_leaves):
            if isinstance(space, gym.spaces.Box):
                n = int(space.shape[0])
                mean = out[:, offset : offset + n]
                log_std = self.log_std[std_offset : std_offset + n]
                std_offset += n
                eps = torch.zeros_like(mean) if noise is None else noise[:, noise_offset : noise_offset + n]
                action = mean + eps * log_std.exp()
                logp = logp - 0.5 * (eps * eps).sum(-1) - log_std.sum() - n * _HALF_LOG_2PI
                dist_inputs += [mean, log_std.expand_as(mean)]
                module_actions.append(action)
                env_actions.append(self._to_env(action, i))
            elif isinstance(space, gym.spaces.MultiDiscrete):
                n = leaf_size(space)
                components, start = [], 0
                for k in (int(k) for k in space.nvec):
                    u = None if noise is None else noise[:, noise_offset + start : noise_offset + start + k]
                    action, component_logp = _categorical(out[:, offset + start : offset + start + k], u)
                    components.append(action)
                    logp = logp + component_logp
                    start += k
                dist_inputs.append(out[:, offset : offset + n])
                module_actions.append(torch.stack(components, dim=-1))
                env_actions.append(module_actions[-1])
            else:
                assert isinstance(space, gym.spaces.Discrete)
                n = int(space.n)
                u = None if noise is None else noise[:, noise_offset : noise_offset + n]
                action, component_logp = _categorical(out[:, offset : offset + n], u)
                logp = logp + component_logp
                dist_inputs.append(out[:, offset : offset + n])
                module_actions.append(action)
                env_actions.append(action + int(space.start))
            offset += n
            noise_offset += n
        return (*env_actions, *module_actions, logp, torch.cat(dist_inputs, dim=-1), obs)

    def _to_env(self, action: torch.Tensor, leaf: int) -> torch.Tensor:
        """RLlib's ``unsquash_action`` / ``clip_action`` (``algorithms.sampling.batched_connectors``)."""
        low, high = getattr(self, f"low_{leaf}"), getattr(self, f"high_{leaf}")
        if self.normalize_actions:
            if not self.bounded[leaf]:
                return action  # as RLlib: unbounded Boxes are left alone
            return torch.clamp(low + (action + 1.0) * (high - low) / 2.0, low, high)
        if self.clip_actions:
            return torch.clamp(action, low, high)
        return action

    def example_inputs(self, batch: int = 2) -> tuple[torch.Tensor, ...]:
        """Inputs of the right dtypes and shapes (for tracing)."""
        xs: list[torch.Tensor] = []
        for _, space in self.obs_leaves:
            sample = np.stack([space.sample() for _ in range(batch)]).astype(input_dtype(space))
            xs.append(torch.from_numpy(sample))
        if not self.deterministic:
            xs.append(torch.rand(batch, self.noise_size))
        return tuple(xs)


def space_to_json(space: gym.Space) -> dict[str, Any]:
    """A JSON description of a gymnasium space (non-finite bounds as the strings "inf" / "-inf")."""

    def bound(a: np.ndarray) -> Any:
        return tree.map_structure(lambda v: v if math.isfinite(v) else ("inf" if v > 0 else "-inf"), a.tolist())

    if isinstance(space, gym.spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": bound(space.low),
            "high": bound(space.high),
        }
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, gym.spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": np.asarray(space.nvec).tolist()}
    if isinstance(space, gym.spaces.Dict):
        return {"type": "Dict", "spaces": {k: space_to_json(s) for k, s in space.spaces.items()}}
    if isinstance(space, gym.spaces.Tuple):
        return {"type": "Tuple", "spaces": [space_to_json(s) for s in space.spaces]}
    raise ValueError(f"space {space} cannot be described")
