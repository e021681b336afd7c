"""PopArt: statistics track the targets and the critic's outputs are preserved exactly."""

from __future__ import annotations

import torch
from torch import nn

from algorithms.ops.popart import PopArt


def test_preserves_outputs_and_tracks_statistics():
    torch.manual_seed(0)
    head = nn.Linear(8, 1).double()
    mean, std = torch.zeros((), dtype=torch.float64), torch.ones((), dtype=torch.float64)
    h = torch.randn(32, 8, dtype=torch.float64)
    popart = PopArt(beta=0.1)
    for _ in range(200):
        before = std * head(h).squeeze(-1) + mean
        popart.update(50.0 + 10.0 * torch.randn(256, dtype=torch.float64), mean, std, head)
        after = std * head(h).squeeze(-1) + mean
        torch.testing.assert_close(after, before, rtol=1e-10, atol=1e-9)
    assert abs(float(mean) - 50.0) < 2.0
    assert 7.0 < float(std) < 13.0


def test_rejects_bad_beta():
    import pytest

    with pytest.raises(ValueError, match="value_norm_beta"):
        PopArt(beta=0.0)


def test_empty_targets_leave_statistics_alone():
    head = nn.Linear(2, 1)
    mean, std = torch.tensor(1.0), torch.tensor(2.0)
    PopArt(beta=0.5).update(torch.zeros(0), mean, std, head)
    assert float(mean) == 1.0 and float(std) == 2.0
