"""V-trace off-policy targets (Espeholt et al. 2018, "IMPALA", §4.1), time-major, torch only.

With importance ratios ``π(a_t|x_t) / μ(a_t|x_t) = exp(target_logp_t − behaviour_logp_t)``::

    ρ_t   = min(ρ̄, ratio_t)                       clip_rho_threshold
    c_t   = λ · min(c̄, ratio_t)                   clip_c_threshold, lambda_
    δ_t   = ρ_t (r_t + γ_t V(x_{t+1}) − V(x_t))    γ_t = discounts[t] = γ (1 − terminated_t)
    v_s   = V(x_s) + Σ_{t≥s} (Π_{i=s}^{t−1} γ_i c_i) δ_t                       (eq. 1)
          = V(x_s) + δ_s + γ_s c_s (v_{s+1} − V(x_{s+1}))                      (recursive form)
    A^pg_s = min(ρ̄_pg, ratio_s) (r_s + γ_s v_{s+1} − V(x_s))                  (eq. 4)

with ``V(x_T) = v_T = bootstrap_value``. Both outputs are detached (they are targets).

``mask`` (optional, ``[T, B]``, 1 = real step) zeroes ``ρ_t`` and ``c_t`` on padding and on the
bootstrap-only step RLlib appends to each trajectory chunk: there ``δ_t = 0`` and ``v_t = V(x_t)``, so
the chunk's last real step bootstraps from ``V(x_t)`` and nothing leaks across chunk boundaries.
"""

from __future__ import annotations

from typing import NamedTuple

import torch


class VTraceReturns(NamedTuple):
    """``vs``: value targets ``v_s`` ``[T, B]``; ``pg_advantages``: ``A^pg_s`` ``[T, B]``."""

    vs: torch.Tensor
    pg_advantages: torch.Tensor


@torch.no_grad()
def vtrace(
    behaviour_logp: torch.Tensor,
    target_logp: torch.Tensor,
    rewards: torch.Tensor,
    values: torch.Tensor,
    bootstrap_value: torch.Tensor,
    discounts: torch.Tensor,
    *,
    clip_rho_threshold: float | None = 1.0,
    clip_c_threshold: float | None = 1.0,
    clip_pg_rho_threshold: float | None = 1.0,
    lambda_: float = 1.0,
    mask: torch.Tensor | None = None,
) -> VTraceReturns:
    """V-trace targets for ``[T, B]`` inputs (``bootstrap_value`` is ``[B]``); a threshold of None means no clip."""
    if values.dim() != 2:
        raise ValueError(f"vtrace: values must be time-major [T, B], got shape {tuple(values.shape)}")
    if bootstrap_value.shape != values.shape[1:]:
        raise ValueError(
            f"vtrace: bootstrap_value must be [B]={tuple(values.shape[1:])}, got {tuple(bootstrap_value.shape)}"
        )
    dtype = values.dtype
    ratios = torch.exp(target_logp.to(dtype) - behaviour_logp.to(dtype))
    rhos = ratios if clip_rho_threshold is None else ratios.clamp(max=clip_rho_threshold)
    cs = lambda_ * (ratios if clip_c_threshold is None else ratios.clamp(max=clip_c_threshold))
    pg_rhos = ratios if clip_pg_rho_threshold is None else ratios.clamp(max=clip_pg_rho_threshold)
    if mask is not None:  # where(), not a product: a masked step's ratio may overflow to inf
        keep = mask > 0
        zero = torch.zeros((), dtype=dtype, device=values.device)
        rhos, cs, pg_rhos = torch.where(keep, rhos, zero), torch.where(keep, cs, zero), torch.where(keep, pg_rhos, zero)

    values_tp1 = torch.cat([values[1:], bootstrap_value.unsqueeze(0)], dim=0)
    deltas = rhos * (rewards + discounts * values_tp1 - values)

    # Backward recursion: (v_s − V_s) = δ_s + γ_s c_s (v_{s+1} − V_{s+1}); one fused op per step
    # (a learner minibatch is often one or a few rows, so the per-op overhead is the cost).
    step_deltas, step_decays = deltas.unbind(0), (discounts * cs).unbind(0)
    acc = torch.zeros_like(bootstrap_value)
    backwards = []
    for t in range(values.shape[0] - 1, -1, -1):
        acc = torch.addcmul(step_deltas[t], step_decays[t], acc)
        backwards.append(acc)
    vs = values + torch.stack(backwards[::-1])

    vs_tp1 = torch.cat([vs[1:], bootstrap_value.unsqueeze(0)], dim=0)
    pg_advantages = pg_rhos * (rewards + discounts * vs_tp1 - values)
    return VTraceReturns(vs=vs.detach(), pg_advantages=pg_advantages.detach())
