"""V-trace PPO loss terms, framework-free apart from torch; every mean is over the ``weights`` mask.

Decoupled clipped surrogate (Schulman et al. 2017, eq. 7; Hilton et al. 2021, "Batch size-invariance
for policy optimization", eq. 3). With ``π_prox`` the policy at the start of this batch's update and
``A^pg_s = min(ρ̄_pg, π_prox/μ)(r_s + γ_s v_{s+1} − V(x_s))`` V-trace's policy-gradient advantage::

    r_s(θ) = π_θ(a_s|x_s) / π_prox(a_s|x_s)
    L^CLIP = −E[min(r_s A_s, clip(r_s, 1 − ε, 1 + ε) A_s)]

Value loss ``L^V = ½ E[(v_φ(x_s) − ṽ_s)²]`` (targets in normalised units under PopArt); entropy
bonus ``H = E[H(π_θ(·|x_s))]``; KL penalty ``β E[KL(μ(·|x_s) ‖ π_θ(·|x_s))]``. Total::

    L = L^CLIP + c_V L^V − c_H H + β KL
"""

from __future__ import annotations

import torch


def masked_mean(x: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Σ w x / max(Σ w, 1); steps with w = 0 contribute nothing, even if x is inf or NaN there."""
    return torch.where(weights > 0, x * weights, torch.zeros_like(x)).sum() / weights.sum().clamp(min=1.0)


def normalize_advantages(advantages: torch.Tensor, weights: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """(A − mean) / (std + eps), statistics over the weighted steps only."""
    mean = masked_mean(advantages, weights)
    var = masked_mean((advantages - mean) ** 2, weights)
    return (advantages - mean) / (var.sqrt() + eps)


def clipped_surrogate_loss(
    logp: torch.Tensor, prox_logp: torch.Tensor, advantages: torch.Tensor, weights: torch.Tensor, clip_param: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``L^CLIP`` and the fraction of weighted steps whose ratio lies outside ``[1 − ε, 1 + ε]``."""
    ratio = torch.exp(torch.clamp(logp - prox_logp, max=20.0))  # finite, so 0-weight steps get 0 gradient
    surrogate = torch.minimum(ratio * advantages, ratio.clamp(1.0 - clip_param, 1.0 + clip_param) * advantages)
    clipped = ((ratio - 1.0).abs() > clip_param).to(ratio.dtype)
    return -masked_mean(surrogate, weights), masked_mean(clipped, weights)


def value_loss(values: torch.Tensor, targets: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``½ E[(V − target)²]``."""
    return 0.5 * masked_mean((values - targets.detach()) ** 2, weights)


def adapt_kl_coeff(kl_coeff: float, mean_kl: float, kl_target: float, kl_coeff_min: float = 0.0) -> float:
    """PPO's adaptive KL coefficient (Schulman et al. 2017, §4): ×1.5 above 2·target, ÷1.5 below ½·target,
    never below ``kl_coeff_min`` (from a floor β_min, β is back at β₀ after log(β₀/β_min)/log 1.5 updates)."""
    if mean_kl > 2.0 * kl_target:
        return kl_coeff * 1.5
    if mean_kl < 0.5 * kl_target:
        return max(kl_coeff / 1.5, kl_coeff_min)
    return kl_coeff
