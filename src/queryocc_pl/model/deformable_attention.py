"""Multi-scale deformable attention (Deformable DETR) in pure PyTorch, and the BEV pyramid it runs on.

The sampling core follows the reference PyTorch path of MSDeformAttn: every query predicts, per
head, level and point, an offset from its reference point and a weight; values are read with
``F.grid_sample`` (bilinear, zero padding, ``align_corners=False``) and summed. No custom kernels.

For speed the attention does not run on the full-resolution BEV (625^2 = 390k tokens in the
paper config) but on a pyramid at BEV strides ``(2, 4, 8)`` by default, built by stride-2
convolutions; the attention output of each level is upsampled back to full resolution, projected
by a 1x1 convolution and added to the input (a residual). Each layer is pre-norm:
``t = t + Attn(LN(t) + pos)``, ``t = t + FFN(LN(t))``.

Coordinates: a BEV level is ``(b, c, x, y)``; grid_sample's horizontal axis is the last dim (ego
y) and its vertical axis dim -2 (ego x), so reference points are ``(y, x)`` in [0, 1].
"""

from __future__ import annotations

import math
from typing import Final

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor, nn

from queryocc_pl.model.encoder import group_norm
from queryocc_pl.model.point_encoding import FourierFeatures

#: Fourier bands of the pyramid tokens' positional embedding (unit coordinates in [-1, 1]).
_POS_BANDS: Final = 8
_POS_MAX_FREQ: Final = 32.0


def ms_deform_attn_sample(
    values: list[Tensor],
    sampling_locations: Float[Tensor, "b q heads levels points 2"],
    attention_weights: Float[Tensor, "b q heads levels points"],
) -> Float[Tensor, "b q c"]:
    """The deformable-attention core: weighted bilinear samples of every level's values.

    Args:
        values: per level, ``(b * heads, head_dim, H_l, W_l)``.
        sampling_locations: in [0, 1] (horizontal, vertical) per level.
        attention_weights: softmax-normalised over (levels, points).

    Returns:
        ``(b, q, heads * head_dim)``.
    """
    b, q, heads = sampling_locations.shape[:3]
    head_dim = values[0].shape[1]
    grids = 2.0 * sampling_locations - 1.0
    out = None
    for level, value in enumerate(values):
        grid = grids[:, :, :, level].transpose(1, 2).flatten(0, 1)  # (b*heads, q, points, 2)
        sampled = F.grid_sample(
            value, grid.to(value.dtype), mode="bilinear", padding_mode="zeros", align_corners=False
        )  # (b*heads, head_dim, q, points)
        weight = attention_weights[:, :, :, level].transpose(1, 2).flatten(0, 1).unsqueeze(1)
        term = (sampled * weight.to(sampled.dtype)).sum(-1)  # (b*heads, head_dim, q)
        out = term if out is None else out + term
    assert out is not None
    return out.view(b, heads, head_dim, q).permute(0, 3, 1, 2).reshape(b, q, heads * head_dim)


class MultiScaleDeformableAttention(nn.Module):
    """MSDeformAttn: queries attend to ``n_points`` learned locations per head and level."""

    def __init__(self, dim: int, n_heads: int = 8, n_levels: int = 3, n_points: int = 4) -> None:
        super().__init__()
        if dim % n_heads != 0:
            raise ValueError(f"deformable attention: dim {dim} not divisible by {n_heads} heads")
        self.n_heads, self.n_levels, self.n_points = n_heads, n_levels, n_points
        self.sampling_offsets = nn.Linear(dim, n_heads * n_levels * n_points * 2)
        self.attention_weights = nn.Linear(dim, n_heads * n_levels * n_points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        # Deformable DETR's init: biases fanning the points out along one direction per head at
        # radii 1..n_points cells, uniform attention. Its zero weights would leave the query
        # (hence the positional embedding) without gradient on the first step, so we use a
        # small random init (offsets ~0.1 cell) instead.
        nn.init.normal_(self.sampling_offsets.weight, std=1e-2)
        angles = torch.arange(self.n_heads, dtype=torch.float32) * (2.0 * math.pi / self.n_heads)
        directions = torch.stack([angles.cos(), angles.sin()], -1)
        directions = directions / directions.abs().max(-1, keepdim=True).values
        radii = torch.arange(1, self.n_points + 1, dtype=torch.float32)
        bias = directions[:, None, None, :] * radii[None, None, :, None]
        bias = bias.expand(self.n_heads, self.n_levels, self.n_points, 2)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(bias.reshape(-1))
        nn.init.normal_(self.attention_weights.weight, std=1e-2)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(
        self,
        query: Float[Tensor, "b q c"],
        reference_points: Float[Tensor, "b q 2"],
        value_tokens: Float[Tensor, "b t c"],
        level_shapes: list[tuple[int, int]],
    ) -> Float[Tensor, "b q c"]:
        """Attend from ``query`` to the flattened multi-level ``value_tokens``.

        Args:
            query: query features (with positional embedding).
            reference_points: (horizontal, vertical) in [0, 1], shared by all levels.
            value_tokens: all levels flattened and concatenated, row-major per level.
            level_shapes: ``(H_l, W_l)`` per level, summing to ``t`` tokens.
        """
        b, q, c = query.shape
        heads, levels, points = self.n_heads, self.n_levels, self.n_points
        if len(level_shapes) != levels:
            raise ValueError(
                f"deformable attention: expected {levels} levels, got {len(level_shapes)}"
            )
        value = self.value_proj(value_tokens)
        values = []
        for (h, w), chunk in zip(
            level_shapes, value.split([h * w for h, w in level_shapes], 1), strict=True
        ):
            values.append(
                chunk.view(b, h, w, heads, c // heads).permute(0, 3, 4, 1, 2).flatten(0, 1)
            )
        offsets = self.sampling_offsets(query).view(b, q, heads, levels, points, 2)
        # Offsets are in cells of each level; filled with scalars (no host->device copy).
        inv_size = offsets.new_empty(levels, 2)
        for level, (h, w) in enumerate(level_shapes):
            inv_size[level, 0] = 1.0 / w
            inv_size[level, 1] = 1.0 / h
        locations = reference_points[:, :, None, None, None, :] + offsets * inv_size[:, None, :]
        weights = self.attention_weights(query).view(b, q, heads, levels * points)
        weights = weights.float().softmax(-1).view(b, q, heads, levels, points)
        return self.output_proj(ms_deform_attn_sample(values, locations, weights).to(query.dtype))


class DeformableEncoderLayer(nn.Module):
    """Pre-norm deformable self-attention over the pyramid tokens plus an FFN."""

    def __init__(self, dim: int, n_heads: int, n_levels: int, n_points: int, ffn_ratio: float):
        super().__init__()
        self.norm_attn = nn.LayerNorm(dim)
        self.attn = MultiScaleDeformableAttention(dim, n_heads, n_levels, n_points)
        self.norm_ffn = nn.LayerNorm(dim)
        hidden = max(1, round(dim * ffn_ratio))
        self.ffn = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(
        self,
        tokens: Float[Tensor, "b t c"],
        pos: Float[Tensor, "b t c"],
        reference_points: Float[Tensor, "b t 2"],
        level_shapes: list[tuple[int, int]],
    ) -> Float[Tensor, "b t c"]:
        normed = self.norm_attn(tokens)
        tokens = tokens + self.attn(normed + pos, reference_points, normed, level_shapes)
        return tokens + self.ffn(self.norm_ffn(tokens))


class DeformablePyramid(nn.Module):
    """Deformable attention on a downsampled BEV pyramid, fused back as a residual."""

    def __init__(
        self,
        channels: int,
        strides: tuple[int, ...] = (2, 4, 8),
        n_layers: int = 4,
        n_heads: int = 8,
        n_points: int = 4,
        ffn_ratio: float = 2.0,
    ) -> None:
        super().__init__()
        if (
            not strides
            or any(s < 1 or s & (s - 1) for s in strides)
            or list(strides) != sorted(set(strides))
        ):
            raise ValueError(f"bev.attention_strides must be increasing powers of 2, got {strides}")
        self.strides = tuple(strides)
        downs = []
        previous = 1
        for stride in self.strides:
            steps = int(math.log2(stride // previous))
            layers: list[nn.Module] = []
            for _ in range(steps):
                layers += [
                    nn.Conv2d(channels, channels, 3, stride=2, padding=1),
                    group_norm(channels),
                ]
            downs.append(nn.Sequential(*layers) if layers else nn.Identity())
            previous = stride
        self.downs = nn.ModuleList(downs)
        n_levels = len(self.strides)
        self.level_embed = nn.Parameter(torch.randn(n_levels, channels) * 0.02)
        self.pos_fourier = FourierFeatures(n_bands=_POS_BANDS, min_freq=1.0, max_freq=_POS_MAX_FREQ)
        self.pos_proj = nn.Linear(self.pos_fourier.out_dim(2), channels)
        self.layers = nn.ModuleList(
            DeformableEncoderLayer(channels, n_heads, n_levels, n_points, ffn_ratio)
            for _ in range(n_layers)
        )
        self.norm_out = nn.LayerNorm(channels)
        self.up_projs = nn.ModuleList(nn.Conv2d(channels, channels, 1) for _ in self.strides)

    @staticmethod
    def _reference_points(h: int, w: int, device: torch.device) -> Float[Tensor, "hw 2"]:
        """Cell centres of an ``h x w`` level as (horizontal, vertical) in [0, 1], row-major."""
        rows = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) / h
        cols = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) / w
        vv, hh = torch.meshgrid(rows, cols, indexing="ij")
        return torch.stack([hh, vv], dim=-1).reshape(-1, 2)

    def forward(self, bev: Float[Tensor, "b c x y"]) -> Float[Tensor, "b c x y"]:
        b, c = bev.shape[:2]
        levels, shapes, refs, level_ids = [], [], [], []
        x = bev
        for i, down in enumerate(self.downs):
            x = down(x)
            levels.append(x.flatten(2).transpose(1, 2))  # (b, h*w, c)
            h, w = x.shape[-2:]
            shapes.append((h, w))
            refs.append(self._reference_points(h, w, bev.device))
            level_ids.append(torch.full((h * w,), i, device=bev.device, dtype=torch.long))
        tokens = torch.cat(levels, dim=1)  # (b, t, c)
        reference = torch.cat(refs, dim=0)  # (t, 2)
        pos = (
            self.pos_proj(self.pos_fourier(2.0 * reference - 1.0).to(self.pos_proj.weight))
            + self.level_embed[torch.cat(level_ids)]
        )
        pos = pos.to(tokens.dtype).unsqueeze(0).expand(b, -1, -1)
        reference = reference.unsqueeze(0).expand(b, -1, -1)
        for layer in self.layers:
            tokens = layer(tokens, pos, reference, shapes)
        tokens = self.norm_out(tokens)
        out = bev
        for (h, w), chunk, proj in zip(
            shapes, tokens.split([h * w for h, w in shapes], 1), self.up_projs, strict=True
        ):
            level = chunk.transpose(1, 2).reshape(b, c, h, w)
            level = proj(level)
            if (h, w) != tuple(bev.shape[-2:]):
                level = F.interpolate(
                    level, size=bev.shape[-2:], mode="bilinear", align_corners=False
                )
            out = out + level
        return out
