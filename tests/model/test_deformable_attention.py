"""Deformable attention core against a plain bilinear loop, and the BEV pyramid."""

from __future__ import annotations

import torch

from queryocc_pl.model.deformable_attention import (
    DeformablePyramid,
    MultiScaleDeformableAttention,
    ms_deform_attn_sample,
)


def _bilinear_reference(value: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """Zero-padded bilinear read of ``value`` (c, H, W) at normalised (x, y) in [0, 1]."""
    _, h, w = value.shape
    px, py = x * w - 0.5, y * h - 0.5  # align_corners=False
    x0, y0 = int(torch.floor(torch.tensor(px))), int(torch.floor(torch.tensor(py)))
    out = torch.zeros(value.shape[0], dtype=value.dtype)
    for xi, wx in ((x0, 1 - (px - x0)), (x0 + 1, px - x0)):
        for yi, wy in ((y0, 1 - (py - y0)), (y0 + 1, py - y0)):
            if 0 <= xi < w and 0 <= yi < h:
                out = out + wx * wy * value[:, yi, xi]
    return out


def test_sampling_core_matches_bilinear_loop() -> None:
    generator = torch.Generator().manual_seed(0)
    b, q, heads, points, head_dim = 2, 3, 2, 2, 4
    shapes = [(5, 7), (3, 4)]
    values = [
        torch.randn(b * heads, head_dim, h, w, generator=generator, dtype=torch.float64)
        for h, w in shapes
    ]
    locations = (
        torch.rand(b, q, heads, 2, points, 2, generator=generator, dtype=torch.float64) * 1.2 - 0.1
    )
    weights = torch.rand(b, q, heads, 2, points, generator=generator, dtype=torch.float64)
    out = ms_deform_attn_sample(values, locations, weights)
    assert out.shape == (b, q, heads * head_dim)
    ref = torch.zeros_like(out)
    for bi in range(b):
        for qi in range(q):
            for hi in range(heads):
                acc = torch.zeros(head_dim, dtype=torch.float64)
                for li, value in enumerate(values):
                    for pi in range(points):
                        x, y = locations[bi, qi, hi, li, pi].tolist()
                        acc = acc + weights[bi, qi, hi, li, pi] * _bilinear_reference(
                            value[bi * heads + hi], x, y
                        )
                ref[bi, qi, hi * head_dim : (hi + 1) * head_dim] = acc
    assert torch.allclose(out, ref, atol=1e-10)


def test_attention_initial_offsets_fan_out_per_head() -> None:
    attn = MultiScaleDeformableAttention(dim=8, n_heads=4, n_levels=2, n_points=3)
    bias = attn.sampling_offsets.bias.view(4, 2, 3, 2)
    # Head 0 points along +x at radii 1, 2, 3 cells on every level; head 1 along +y.
    assert bias[0, 1].tolist() == [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]
    assert torch.allclose(bias[1, 0], torch.tensor([[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]), atol=1e-6)


def test_pyramid_keeps_shape_and_mixes_far_cells() -> None:
    torch.manual_seed(0)
    pyramid = DeformablePyramid(channels=8, strides=(2, 4), n_layers=1, n_heads=2, n_points=2)
    bev = torch.zeros(1, 8, 16, 16)
    out = pyramid(bev)
    assert out.shape == (1, 8, 16, 16)
    bump = bev.clone()
    bump[:, :, 0, 0] = 5.0
    delta = (pyramid(bump) - out).abs().sum(1)[0]
    # A change in one corner cell reaches cells 8 away through the stride-4 level's attention.
    assert delta[8:, 8:].max().item() > 1e-6
