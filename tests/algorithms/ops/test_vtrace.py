"""V-trace against the paper's sum (eq. 1) computed naively, hand fixtures, and its properties."""

from __future__ import annotations

import math

import pytest
import torch

from algorithms.ops.vtrace import vtrace


def naive_vtrace(blogp, tlogp, rewards, values, bootstrap, discounts, rho_bar, c_bar, pg_rho_bar, lam):
    """O(T²) transcription of eq. 1 and eq. 4, one scalar at a time."""
    T, B = values.shape
    ratio = torch.exp(tlogp - blogp)

    def clip(x, bar):
        return x if bar is None else min(x, bar)

    vs = torch.zeros(T, B, dtype=torch.float64)
    pg = torch.zeros(T, B, dtype=torch.float64)
    for b in range(B):
        V = [float(v) for v in values[:, b]] + [float(bootstrap[b])]
        for s in range(T):
            total, coef = V[s], 1.0
            for t in range(s, T):
                rho_t = clip(float(ratio[t, b]), rho_bar)
                delta = rho_t * (float(rewards[t, b]) + float(discounts[t, b]) * V[t + 1] - V[t])
                total += coef * delta
                coef *= float(discounts[t, b]) * lam * clip(float(ratio[t, b]), c_bar)
            vs[s, b] = total
        for s in range(T):
            v_next = float(vs[s + 1, b]) if s + 1 < T else V[T]
            rho_pg = clip(float(ratio[s, b]), pg_rho_bar)
            pg[s, b] = rho_pg * (float(rewards[s, b]) + float(discounts[s, b]) * v_next - V[s])
    return vs, pg


def random_inputs(T=9, B=4, seed=0, log_ratio_scale=1.5):
    g = torch.Generator().manual_seed(seed)
    blogp = -torch.rand(T, B, generator=g, dtype=torch.float64) * 2
    # log-ratios in about [-3, 3]: many ratios fall below and above every threshold tried.
    tlogp = blogp + log_ratio_scale * torch.randn(T, B, generator=g, dtype=torch.float64)
    rewards = torch.randn(T, B, generator=g, dtype=torch.float64)
    values = torch.randn(T, B, generator=g, dtype=torch.float64)
    bootstrap = torch.randn(B, generator=g, dtype=torch.float64)
    terminated = (torch.rand(T, B, generator=g) < 0.15).double()
    discounts = 0.95 * (1 - terminated)
    return blogp, tlogp, rewards, values, bootstrap, discounts


@pytest.mark.parametrize(
    "rho_bar,c_bar,pg_rho_bar,lam",
    [(1.0, 1.0, 1.0, 1.0), (0.8, 1.2, 2.0, 0.9), (2.0, 0.5, 0.7, 0.95), (None, None, None, 1.0), (1.0, 1.0, 1.0, 0.0)],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_naive_sum(seed, rho_bar, c_bar, pg_rho_bar, lam):
    blogp, tlogp, rewards, values, bootstrap, discounts = random_inputs(seed=seed)
    ratio = torch.exp(tlogp - blogp)
    for bar in (rho_bar, c_bar, pg_rho_bar):
        if bar is not None:  # the inputs really cross the threshold both ways
            assert (ratio < bar).any() and (ratio > bar).any()
    out = vtrace(
        blogp,
        tlogp,
        rewards,
        values,
        bootstrap,
        discounts,
        clip_rho_threshold=rho_bar,
        clip_c_threshold=c_bar,
        clip_pg_rho_threshold=pg_rho_bar,
        lambda_=lam,
    )
    vs, pg = naive_vtrace(blogp, tlogp, rewards, values, bootstrap, discounts, rho_bar, c_bar, pg_rho_bar, lam)
    torch.testing.assert_close(out.vs, vs, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(out.pg_advantages, pg, rtol=1e-10, atol=1e-10)


def test_hand_computed_fixture():
    """T=2, γ=0.9, V=[1,2], V_boot=3, r=[1,1], ratios=[2, 0.5] (worked out by hand)."""
    blogp = torch.zeros(2, 1)
    tlogp = torch.tensor([[math.log(2.0)], [math.log(0.5)]])
    out = vtrace(
        blogp, tlogp, torch.ones(2, 1), torch.tensor([[1.0], [2.0]]), torch.tensor([3.0]), torch.full((2, 1), 0.9)
    )
    # δ1 = 0.5·(1 + 0.9·3 − 2) = 0.85, δ0 = 1·(1 + 0.9·2 − 1) = 1.8
    # v1 = 2 + 0.85 = 2.85, v0 = 1 + 1.8 + 0.9·1·0.85 = 3.565
    # A0 = 1·(1 + 0.9·2.85 − 1) = 2.565, A1 = 0.5·(1 + 0.9·3 − 2) = 0.85
    torch.testing.assert_close(out.vs, torch.tensor([[3.565], [2.85]]))
    torch.testing.assert_close(out.pg_advantages, torch.tensor([[2.565], [0.85]]))


def test_on_policy_equals_bootstrapped_discounted_returns():
    _, _, rewards, values, bootstrap, discounts = random_inputs(T=12, B=3, seed=5)
    logp = -torch.rand(12, 3, dtype=torch.float64)
    out = vtrace(
        logp,
        logp,
        rewards,
        values,
        bootstrap,
        discounts,
        clip_rho_threshold=1.5,
        clip_c_threshold=1.0,
        clip_pg_rho_threshold=1.0,
        lambda_=1.0,
    )
    returns = torch.zeros_like(values)
    acc = bootstrap.clone()
    for t in reversed(range(12)):
        acc = rewards[t] + discounts[t] * acc
        returns[t] = acc
    torch.testing.assert_close(out.vs, returns)
    vs_tp1 = torch.cat([returns[1:], bootstrap[None]])
    torch.testing.assert_close(out.pg_advantages, rewards + discounts * vs_tp1 - values)


def test_cut_at_zero_discount_equals_separate_traces():
    blogp, tlogp, rewards, values, bootstrap, discounts = random_inputs(T=10, B=2, seed=3)
    discounts = torch.full_like(discounts, 0.9)
    discounts[4] = 0.0  # episode ends after step 4
    joint = vtrace(blogp, tlogp, rewards, values, bootstrap, discounts)
    first = vtrace(blogp[:5], tlogp[:5], rewards[:5], values[:5], values[5], discounts[:5])
    second = vtrace(blogp[5:], tlogp[5:], rewards[5:], values[5:], bootstrap, discounts[5:])
    torch.testing.assert_close(joint.vs, torch.cat([first.vs, second.vs]))
    torch.testing.assert_close(joint.pg_advantages, torch.cat([first.pg_advantages, second.pg_advantages]))


@pytest.mark.parametrize("dtype", [torch.float16, torch.float32, torch.float64])
def test_keeps_dtype_and_detaches(dtype):
    blogp, tlogp, rewards, values, bootstrap, discounts = (x.to(dtype) for x in random_inputs(seed=1))
    values.requires_grad_(True)
    out = vtrace(blogp, tlogp, rewards, values, bootstrap, discounts)
    assert out.vs.dtype == dtype and out.pg_advantages.dtype == dtype
    assert not out.vs.requires_grad and not out.pg_advantages.requires_grad


def test_rejects_wrong_shapes():
    blogp, tlogp, rewards, values, bootstrap, discounts = random_inputs()
    with pytest.raises(ValueError, match="bootstrap_value"):
        vtrace(blogp, tlogp, rewards, values, bootstrap[:2], discounts)


def test_mask_stops_traces_at_bootstrap_steps():
    """A masked step acts as the chunk's bootstrap: the step before it sees V there, not a δ."""
    blogp, tlogp, rewards, values, bootstrap, discounts = random_inputs(T=8, B=2, seed=4)
    discounts = torch.full_like(discounts, 0.9)
    mask = torch.ones_like(values)
    mask[3] = 0.0  # step 3 is the bootstrap-only step of the first chunk (its discount is 0)
    discounts[3] = 0.0
    joint = vtrace(blogp, tlogp, rewards, values, bootstrap, discounts, mask=mask)
    first = vtrace(blogp[:3], tlogp[:3], rewards[:3], values[:3], values[3], discounts[:3])
    second = vtrace(blogp[4:], tlogp[4:], rewards[4:], values[4:], bootstrap, discounts[4:])
    torch.testing.assert_close(joint.vs[:3], first.vs)
    torch.testing.assert_close(joint.vs[4:], second.vs)
    torch.testing.assert_close(joint.vs[3], values[3])
    assert torch.all(joint.pg_advantages[3] == 0)
