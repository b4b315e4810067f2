"""Fourier features and the LCS point encoding P (paper sec. 3.1, supplement "Lift-contract-splat").

For every lifted frustum point ``d`` of a pixel with context feature ``eps``:

    x_d = p_d * eps + (1 - p_d) * e
    f_d = x_d + MLP([x_d, γ(p_v), γ(p_d), γ(t_c), γ(z_d)])

with ``e`` a learned empty-space embedding, ``p_d`` the bin probability, ``p_v`` the cumulative
probability up to and including bin ``d`` (the paper's visibility cue), ``t_c`` the capture time of
the image relative to t0 and ``γ`` Fourier features (16 log-linear bands in [1, 10]). We add the
point's ego height ``z_d`` (normalised to [-1, 1] over the splat's height range) as a fourth
scalar: BEV splatting sums over height, so without it a cell could not tell a kerb from a tree top.
The residual ``x_d +`` keeps LSS's raw feature path open at initialisation.

Speed: the first MLP layer is linear in ``x_d``, so ``W x_d = p_d (W eps) + (1 - p_d) (W e)``;
we apply ``W`` once per *pixel* instead of once per point (``n_depth_bins`` times fewer matmuls).
:func:`point_encoding_reference` is the plain per-point version the tests compare against.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor, nn


class FourierFeatures(nn.Module):
    """``[s, sin(π f s), cos(π f s)]`` per scalar input, ``f`` log-linear in ``[min, max]``."""

    frequencies: Tensor

    def __init__(self, n_bands: int = 16, min_freq: float = 1.0, max_freq: float = 10.0) -> None:
        super().__init__()
        if n_bands < 1 or not 0.0 < min_freq <= max_freq:
            raise ValueError(
                f"FourierFeatures: need n_bands >= 1 and 0 < min_freq <= max_freq, got "
                f"{n_bands}, {min_freq}, {max_freq}"
            )
        self.n_bands = n_bands
        freqs = torch.logspace(math.log10(min_freq), math.log10(max_freq), n_bands)
        self.register_buffer("frequencies", freqs, persistent=False)

    def out_dim(self, n_inputs: int) -> int:
        """Width of the encoding of ``n_inputs`` scalars."""
        return n_inputs * (2 * self.n_bands + 1)

    def forward(self, scalars: Float[Tensor, "*batch scalars"]) -> Float[Tensor, "*batch enc"]:
        """Encode ``k`` scalars into ``k * (2 * n_bands + 1)`` features."""
        angles = math.pi * scalars.unsqueeze(-1) * self.frequencies.to(scalars.dtype)
        encoded = torch.cat([scalars.unsqueeze(-1), angles.sin(), angles.cos()], dim=-1)
        return encoded.flatten(-2)


class PointEncoding(nn.Module):
    """The learned point encoding P of the lifted frustum points (module docstring)."""

    N_SCALARS = 4  # p_v, p_d, t_c, z

    def __init__(
        self, channels: int, hidden_dim: int, fourier: FourierFeatures | None = None
    ) -> None:
        super().__init__()
        self.fourier = fourier if fourier is not None else FourierFeatures()
        self.empty_embedding = nn.Parameter(torch.randn(channels) * 0.02)
        self.feature_proj = nn.Linear(channels, hidden_dim)
        self.scalar_proj = nn.Linear(self.fourier.out_dim(self.N_SCALARS), hidden_dim, bias=False)
        self.out_proj = nn.Linear(hidden_dim, channels)

    def forward(
        self,
        context: Float[Tensor, "pix c"],
        probs: Float[Tensor, "pix d"],
        cum_probs: Float[Tensor, "pix d"],
        time_s: Float[Tensor, " pix"],
        z_unit: Float[Tensor, "pix d"],
    ) -> Float[Tensor, "pix d c"]:
        """Encode the ``d`` frustum points of each of ``p`` pixels.

        Args:
            context: per-pixel context feature ``eps``.
            probs: depth-bin probabilities ``p_d``.
            cum_probs: cumulative probabilities ``p_v``.
            time_s: capture time of the pixel's image minus t0, seconds.
            z_unit: ego height of each point mapped to [-1, 1] over the splat's height range.

        Returns:
            ``f_d`` for every point.
        """
        p = probs.unsqueeze(-1)
        mixed = p * context.unsqueeze(1) + (1.0 - p) * self.empty_embedding  # x_d, (p, d, c)
        # W x_d via linearity: one matmul per pixel plus one for e.
        w_context = F.linear(context, self.feature_proj.weight)  # (p, hidden)
        w_empty = F.linear(self.empty_embedding, self.feature_proj.weight)  # (hidden,)
        hidden = p * w_context.unsqueeze(1) + (1.0 - p) * w_empty + self.feature_proj.bias
        scalars = torch.stack(
            [cum_probs, probs, time_s.unsqueeze(-1).expand_as(probs), z_unit], dim=-1
        )
        hidden = hidden + self.scalar_proj(self.fourier(scalars))
        return mixed + self.out_proj(F.silu(hidden))


def point_encoding_reference(
    module: PointEncoding,
    context: Float[Tensor, "pix c"],
    probs: Float[Tensor, "pix d"],
    cum_probs: Float[Tensor, "pix d"],
    time_s: Float[Tensor, " pix"],
    z_unit: Float[Tensor, "pix d"],
) -> Float[Tensor, "pix d c"]:
    """Plain per-point evaluation of ``module`` (concatenate, then one Linear): for tests."""
    p = probs.unsqueeze(-1)
    mixed = p * context.unsqueeze(1) + (1.0 - p) * module.empty_embedding
    scalars = torch.stack([cum_probs, probs, time_s.unsqueeze(-1).expand_as(probs), z_unit], -1)
    inputs = torch.cat([mixed, module.fourier(scalars)], dim=-1)
    weight = torch.cat([module.feature_proj.weight, module.scalar_proj.weight], dim=1)
    hidden = F.linear(inputs, weight, module.feature_proj.bias)
    return mixed + module.out_proj(F.silu(hidden))
