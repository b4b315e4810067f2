"""Depth bins of the categorical depth head: log-linear (paper eq. 1) and uniform.

How we read eq. 1. The paper places bins uniformly up to ``d_near`` and, beyond it, at

    d(r) = (1 - alpha) * d_near * (d_far / d_near) ** r + alpha * (d_near + r * (d_far - d_near))

for ``r`` in [0, 1], a blend (weight ``alpha``) of linear and geometric spacing with
``d(0) = d_near`` and ``d(1) = d_far``. We take ``r`` as the normalised position of a bin within
the far segment (``r = j / (n_far - 1)``), so the far bins start exactly at ``d_near`` and end
exactly at ``d_far``; one extra "infinity" bin at ``infinity_m`` (180 m) covers the rest of the
sensor range. The split between the uniform near segment and the far segment is chosen so that
the uniform step equals, as closely as integer counts allow, the first step of the far segment:
the bin centres then continue smoothly through ``d_near``.
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Float, Int
from torch import Tensor


def _eq1(r: Tensor, d_near_m: float, d_far_m: float, alpha: float) -> Tensor:
    geometric = d_near_m * (d_far_m / d_near_m) ** r
    linear = d_near_m + r * (d_far_m - d_near_m)
    return (1.0 - alpha) * geometric + alpha * linear


def log_linear_depth_bins(
    n_bins: int,
    d_min_m: float,
    d_near_m: float = 40.0,
    d_far_m: float = 100.0,
    alpha: float = 0.3,
    infinity_m: float = 180.0,
) -> Float[Tensor, " d"]:
    """Bin centres in metres: uniform in [d_min, d_near), eq. 1 on [d_near, d_far], then infinity.

    Args:
        n_bins: total number of bins, including the infinity bin (>= 4).
        d_min_m: first bin centre.
        d_near_m: end of the uniform segment, first centre of the eq. 1 segment.
        d_far_m: last centre of the eq. 1 segment.
        alpha: linear share of eq. 1 (0 = purely geometric, 1 = purely linear).
        infinity_m: centre of the last bin.

    Returns:
        ``(n_bins,)`` float32, strictly increasing, ending ``[..., d_far_m, infinity_m]``.
    """
    if n_bins < 4:
        raise ValueError(f"n_bins must be >= 4 (near, far and infinity bins), got {n_bins}")
    if not 0.0 < d_min_m < d_near_m < d_far_m < infinity_m:
        raise ValueError(
            "need 0 < d_min_m < d_near_m < d_far_m < infinity_m, got "
            f"{d_min_m}, {d_near_m}, {d_far_m}, {infinity_m}"
        )
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1], got {alpha}")
    n_finite = n_bins - 1
    # Slope of eq. 1 at r = 0 (metres per unit r).
    slope0 = (1.0 - alpha) * d_near_m * math.log(d_far_m / d_near_m) + alpha * (d_far_m - d_near_m)
    best_n_near, best_mismatch = 1, math.inf
    for n_near in range(1, n_finite - 1):
        n_far = n_finite - n_near  # >= 2: both d_near and d_far are far centres
        near_step = (d_near_m - d_min_m) / n_near
        far_step = slope0 / (n_far - 1)
        mismatch = abs(math.log(near_step / far_step))
        if mismatch < best_mismatch:
            best_n_near, best_mismatch = n_near, mismatch
    n_near = best_n_near
    n_far = n_finite - n_near
    near = torch.linspace(d_min_m, d_near_m, n_near + 1, dtype=torch.float64)[:-1]
    far = _eq1(torch.linspace(0.0, 1.0, n_far, dtype=torch.float64), d_near_m, d_far_m, alpha)
    far[-1] = d_far_m  # exact, independent of floating-point pow
    inf = torch.tensor([infinity_m], dtype=torch.float64)
    return torch.cat([near, far, inf]).to(torch.float32)


def uniform_depth_bins(n_bins: int, d_min_m: float, d_max_m: float) -> Float[Tensor, " d"]:
    """Uniform bin centres from ``d_min_m`` to ``d_max_m`` (the original LSS layout)."""
    if n_bins < 2:
        raise ValueError(f"n_bins must be >= 2, got {n_bins}")
    if not 0.0 < d_min_m < d_max_m:
        raise ValueError(f"need 0 < d_min_m < d_max_m, got {d_min_m}, {d_max_m}")
    return torch.linspace(d_min_m, d_max_m, n_bins, dtype=torch.float32)


def depth_to_bin(
    depth_m: Float[Tensor, "*batch"], centres_m: Float[Tensor, " d"]
) -> Int[Tensor, "*batch"]:
    """Index of the nearest bin centre for each depth (ties go to the farther bin).

    Depths beyond the last centre take the last bin; depths <= 0 (no target) return -1.
    """
    midpoints = 0.5 * (centres_m[1:] + centres_m[:-1])
    index = torch.bucketize(depth_m.contiguous(), midpoints.to(depth_m), right=True)
    return torch.where(depth_m > 0, index, torch.full_like(index, -1))
