"""PPO loss terms against hand-computed values."""

from __future__ import annotations

import math

import torch

from algorithms.ops.losses import adapt_kl_coeff, clipped_surrogate_loss, masked_mean, normalize_advantages, value_loss


def test_clipped_surrogate_by_hand():
    prox = torch.zeros(4)
    logp = torch.log(torch.tensor([1.5, 0.5, 1.1, 1.5]))  # ratios 1.5, 0.5, 1.1, 1.5
    adv = torch.tensor([1.0, -1.0, 2.0, -1.0])
    w = torch.ones(4)
    loss, clip_frac = clipped_surrogate_loss(logp, prox, adv, w, clip_param=0.2)
    # min(r A, clip(r) A): 1.5·1 vs 1.2·1 → 1.2; 0.5·−1 vs 0.8·−1 → −0.8; 1.1·2 = 2.2; 1.5·−1 vs 1.2·−1 → −1.5
    assert math.isclose(float(loss), -(1.2 - 0.8 + 2.2 - 1.5) / 4, rel_tol=1e-6)
    assert math.isclose(float(clip_frac), 3 / 4)


def test_clipped_surrogate_gradient_vanishes_outside_the_trust_region():
    logp = torch.tensor([math.log(1.5)], requires_grad=True)
    loss, _ = clipped_surrogate_loss(logp, torch.zeros(1), torch.ones(1), torch.ones(1), clip_param=0.2)
    loss.backward()
    assert logp.grad.abs().item() == 0.0
    logp = torch.tensor([math.log(1.1)], requires_grad=True)
    loss, _ = clipped_surrogate_loss(logp, torch.zeros(1), torch.ones(1), torch.ones(1), clip_param=0.2)
    loss.backward()
    assert math.isclose(logp.grad.item(), -1.1, rel_tol=1e-6)  # d(−r A)/d log π = −r A


def test_weights_exclude_steps():
    x = torch.tensor([1.0, 100.0, 3.0])
    w = torch.tensor([1.0, 0.0, 1.0])
    assert float(masked_mean(x, w)) == 2.0
    adv = normalize_advantages(x, w)
    assert abs(float(masked_mean(adv, w))) < 1e-6
    assert math.isclose(float(masked_mean(adv**2, w)), 1.0, rel_tol=1e-4)
    assert math.isclose(float(value_loss(torch.tensor([1.0, 5.0, 2.0]), torch.tensor([0.0, 0.0, 0.0]), w)), 1.25)


def test_adaptive_kl_coefficient():
    assert adapt_kl_coeff(0.2, mean_kl=0.05, kl_target=0.01) == 0.2 * 1.5
    assert adapt_kl_coeff(0.2, mean_kl=0.001, kl_target=0.01) == 0.2 / 1.5
    assert adapt_kl_coeff(0.2, mean_kl=0.01, kl_target=0.01) == 0.2


def test_adaptive_kl_coefficient_stops_at_its_floor():
    beta = 0.2
    for _ in range(100):  # small updates only: ÷1.5 each, down to the floor and no further
        beta = adapt_kl_coeff(beta, mean_kl=0.001, kl_target=0.05, kl_coeff_min=1e-3)
    assert beta == 1e-3
    assert adapt_kl_coeff(beta, mean_kl=0.2, kl_target=0.05, kl_coeff_min=1e-3) == 1e-3 * 1.5
    assert adapt_kl_coeff(1e-12, mean_kl=0.001, kl_target=0.05) == 1e-12 / 1.5  # no floor by default
