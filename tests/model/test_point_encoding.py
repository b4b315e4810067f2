"""Fourier features and the point encoding P against its plain per-point reference."""

from __future__ import annotations

import math

import pytest
import torch

from queryocc_pl.model.point_encoding import (
    FourierFeatures,
    PointEncoding,
    point_encoding_reference,
)


def _make_point_inputs(p: int = 7, d: int = 5, c: int = 6, seed: int = 0) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    context = torch.randn(p, c, generator=generator, dtype=torch.float64)
    probs = torch.randn(p, d, generator=generator, dtype=torch.float64).softmax(-1)
    time_s = torch.randn(p, generator=generator, dtype=torch.float64) * 0.1
    z_unit = torch.rand(p, d, generator=generator, dtype=torch.float64) * 2 - 1
    return [context, probs, probs.cumsum(-1), time_s, z_unit]


def test_fourier_features_values() -> None:
    fourier = FourierFeatures(n_bands=2, min_freq=1.0, max_freq=10.0)
    assert fourier.frequencies.tolist() == pytest.approx([1.0, 10.0])
    assert fourier.out_dim(3) == 15
    out = fourier(torch.tensor([[0.5]]))
    # [s, sin(π s), sin(10 π s), cos(π s), cos(10 π s)]
    assert out.squeeze().tolist() == pytest.approx([0.5, 1.0, 0.0, 0.0, -1.0], abs=1e-5)
    paper = FourierFeatures()
    assert paper.frequencies[0].item() == pytest.approx(1.0)
    assert paper.frequencies[-1].item() == pytest.approx(10.0)
    ratios = paper.frequencies[1:] / paper.frequencies[:-1]
    assert torch.allclose(ratios, torch.full((15,), 10 ** (1 / 15)), atol=1e-5)  # log-linear
    assert math.isclose(paper.out_dim(4), 4 * 33)


def test_point_encoding_fast_equals_reference_with_gradients() -> None:
    torch.manual_seed(0)
    module = PointEncoding(channels=6, hidden_dim=9, fourier=FourierFeatures(3)).double()
    inputs = _make_point_inputs()
    inputs[0].requires_grad_(True)
    fast = module(*inputs)
    ref = point_encoding_reference(module, *inputs)
    assert fast.shape == (7, 5, 6)
    assert torch.allclose(fast, ref, atol=1e-10)
    weight = torch.randn_like(fast)
    params = [inputs[0], *module.parameters()]
    grads_fast = torch.autograd.grad((fast * weight).sum(), params)
    grads_ref = torch.autograd.grad((ref * weight).sum(), params)
    for g_fast, g_ref in zip(grads_fast, grads_ref, strict=True):
        assert torch.allclose(g_fast, g_ref, atol=1e-10)


def test_point_encoding_uses_empty_embedding_where_depth_is_unlikely() -> None:
    module = PointEncoding(channels=4, hidden_dim=4, fourier=FourierFeatures(2))
    context, probs, cum, time_s, z_unit = (t.float() for t in _make_point_inputs(c=4))
    probs = torch.zeros_like(probs)
    probs[:, 0] = 1.0
    cum = probs.cumsum(-1)
    out = module(context, probs, cum, time_s, z_unit)
    mlp = out - torch.where(probs[..., None] > 0, context[:, None], module.empty_embedding)
    # x_d is exactly e where p_d = 0 and exactly eps where p_d = 1; the rest is the MLP term.
    expected = module.out_proj(
        torch.nn.functional.silu(
            module.feature_proj(
                torch.where(probs[..., None] > 0, context[:, None], module.empty_embedding)
            )
            + module.scalar_proj(
                module.fourier(
                    torch.stack([cum, probs, time_s[:, None].expand_as(probs), z_unit], -1)
                )
            )
        )
    )
    assert torch.allclose(mlp, expected, atol=1e-5)
