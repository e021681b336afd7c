"""PopArt value-target normalisation (van Hasselt et al. 2016, "Learning values across many orders
of magnitude", Algorithm 1).

Running statistics of the value targets ``v_s`` with exponential decay ``β``::

    μ ← (1 − β) μ + β E[v],    ν ← (1 − β) ν + β E[v²],    σ = sqrt(max(ν − μ², ε²))

The second moment is recovered as ``ν = σ² + μ²``, so ``(μ, σ)`` (module buffers, checkpointed with
the weights) are the whole state. "Preserving outputs precisely": the critic's last layer ``(W, b)``
predicts normalised values, so when ``(μ, σ)`` become ``(μ', σ')`` it is rescaled so that
``σ' (W' h + b') + μ' = σ (W h + b) + μ``::

    W' = W σ / σ',    b' = (σ b + μ − μ') / σ'
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch import nn


class PopArt:
    """Keeps ``module.value_mean`` / ``module.value_std`` and rescales ``head`` to preserve outputs."""

    def __init__(self, beta: float = 0.01, epsilon: float = 1e-4) -> None:
        if not 0.0 < beta <= 1.0:
            raise ValueError(f"value_norm_beta must be in (0, 1], got {beta}")
        self.beta = beta
        self.epsilon = epsilon

    @torch.no_grad()
    def update(self, targets: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, head: nn.Linear) -> None:
        """Fold ``targets`` into the statistics held in ``mean``/``std`` (in place); rescale ``head``."""
        targets = targets.detach().to(mean.dtype).reshape(-1)
        sums = torch.stack([targets.sum(), (targets**2).sum(), torch.tensor(float(targets.numel()), dtype=mean.dtype)])
        if dist.is_available() and dist.is_initialized():  # several learners: every rank joins, one set of statistics
            dist.all_reduce(sums)
        if sums[2] == 0 or not bool(torch.isfinite(sums).all()):  # nothing, or a poisoned batch: no change
            return
        old_mean, old_std = mean.clone(), std.clone()
        new_mean = (1 - self.beta) * old_mean + self.beta * sums[0] / sums[2]
        second_moment = (1 - self.beta) * (old_std**2 + old_mean**2) + self.beta * sums[1] / sums[2]
        new_std = torch.sqrt(torch.clamp(second_moment - new_mean**2, min=self.epsilon**2))
        head.weight.mul_(old_std / new_std)
        head.bias.mul_(old_std).add_(old_mean - new_mean).div_(new_std)
        mean.copy_(new_mean)
        std.copy_(new_std)
