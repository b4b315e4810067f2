"""Dynamic convolution: conditioning on contraction scale and the per-cell reference."""

from __future__ import annotations

import pytest
import torch

from queryocc_pl.model.dynamic_conv import (
    DynamicConv,
    contraction_condition,
    dynamic_conv_reference,
)
from queryocc_pl.model.splat import BEVGridSpec


def test_condition_is_zero_inside_and_positive_outside() -> None:
    grid = BEVGridSpec(grid_size=20)
    condition = contraction_condition(grid)
    assert condition.shape == (2, 20, 20)
    # Cells 2..17 lie inside |u| <= 0.8 (centres at -1 + (2i + 1)/20).
    assert condition[:, 2:18, 2:18].abs().max().item() == pytest.approx(0.0, abs=1e-5)
    assert bool((condition[0, :2] > 0).all())
    assert bool((condition[1, :, 18:] > 0).all())
    # x varies along dim 1 only, y along dim 2 only.
    assert torch.equal(condition[0, :, 0], condition[0, :, 7])
    assert torch.equal(condition[1, 0, :], condition[1, 9, :])


def test_dynamic_conv_equals_per_cell_mixed_kernel() -> None:
    torch.manual_seed(0)
    grid = BEVGridSpec(grid_size=6)
    module = DynamicConv(channels=3, grid=grid, n_kernels=3).double()
    x = torch.randn(2, 3, 6, 6, dtype=torch.float64, requires_grad=True)
    fast = module(x)
    ref = dynamic_conv_reference(module, x)
    assert fast.shape == (2, 3, 6, 6)
    assert torch.allclose(fast, ref, atol=1e-10)
    weight = torch.randn_like(fast)
    params = [x, *module.parameters()]
    for g_fast, g_ref in zip(
        torch.autograd.grad((fast * weight).sum(), params),
        torch.autograd.grad((ref * weight).sum(), params),
        strict=True,
    ):
        assert torch.allclose(g_fast, g_ref, atol=1e-10)
    weights = module.mixing_weights()
    assert torch.allclose(weights.sum(0), torch.ones(6, 6, dtype=torch.float64))
    # Different contraction scales give different kernels at the border than in the centre.
    assert not torch.allclose(weights[:, 0, 0], weights[:, 3, 3])


def test_dynamic_conv_rejects_wrong_grid() -> None:
    module = DynamicConv(channels=2, grid=BEVGridSpec(grid_size=8))
    with pytest.raises(ValueError, match="BEV is 6x6 but the grid"):
        module(torch.zeros(1, 2, 6, 6))
