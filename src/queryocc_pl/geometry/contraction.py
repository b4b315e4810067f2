"""The paper's axis-aligned BEV contraction (eq. 2) and its exact inverse.

Each of x and y is normalised by the high-resolution range ``K_hr`` and mapped to (-1, 1):

    f(k) = beta * k                          for |k| <= 1
    f(k) = sign(k) * (1 - (1 - beta) / |k|)  for |k| > 1,        k = coordinate / K_hr

so the inner ``beta`` fraction of the grid covers ``[-K_hr, K_hr]`` linearly and the rest of
the grid covers everything beyond, out to infinity. The map is continuous (value ``beta`` at
|k| = 1 from both sides) but its slope is not: ``beta`` inside, ``1 - beta`` just outside (0.8
and 0.2 at the paper's beta = 0.8, falling as ``(1 - beta) / k**2`` beyond). It is strictly
increasing, hence invertible on (-1, 1).
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor


def contract(
    xy_m: Float[Tensor, "*batch"], k_hr_m: float = 40.0, beta: float = 0.8
) -> Float[Tensor, "*batch"]:
    """Contract metric coordinates (any shape, applied per element) into (-1, 1).

    Args:
        xy_m: coordinates in metres, e.g. ``(..., 2)`` for x, y; every element is contracted.
        k_hr_m: high-resolution range ``K_hr`` in metres.
        beta: share of the contracted range used for the high-resolution region.

    Returns:
        Contracted coordinates, same shape, in (-1, 1); ``inf`` maps to ``±1``.
    """
    _check_params(k_hr_m, beta)
    k = xy_m / k_hr_m
    abs_k = k.abs()
    inner = abs_k <= 1.0
    # Safe denominator: keeps gradients finite in the branch that torch.where discards.
    safe_abs_k = torch.where(inner, torch.ones_like(abs_k), abs_k)
    outer = torch.sign(k) * (1.0 - (1.0 - beta) / safe_abs_k)
    return torch.where(inner, beta * k, outer)


def uncontract(
    u: Float[Tensor, "*batch"], k_hr_m: float = 40.0, beta: float = 0.8
) -> Float[Tensor, "*batch"]:
    """Exact inverse of :func:`contract`: contracted coordinates in [-1, 1] back to metres.

    ``±1`` maps to ``±inf``; values outside [-1, 1] are not in the image of the contraction
    and raise.
    """
    _check_params(k_hr_m, beta)
    if bool((u.abs() > 1.0).any()):
        raise ValueError("uncontract: input outside [-1, 1] is not a contracted coordinate")
    abs_u = u.abs()
    inner = abs_u <= beta
    gap = torch.where(inner, torch.ones_like(abs_u), 1.0 - abs_u)
    outer = torch.sign(u) * (1.0 - beta) / gap
    return torch.where(inner, u / beta, outer) * k_hr_m


def contraction_scale(
    xy_m: Float[Tensor, "*batch"], k_hr_m: float = 40.0, beta: float = 0.8
) -> Float[Tensor, "*batch"]:
    """Local metres per contracted unit, ``d(coordinate)/d(contracted)``, per element.

    Constant ``k_hr_m / beta`` inside the high-resolution region, growing quadratically beyond;
    the BEV's dynamic convolutions condition on (the log of) this.
    """
    _check_params(k_hr_m, beta)
    abs_k = (xy_m / k_hr_m).abs()
    inner = abs_k <= 1.0
    outer_slope = (1.0 - beta) / abs_k.clamp_min(1.0) ** 2  # d f / d k outside
    slope = torch.where(inner, torch.full_like(abs_k, beta), outer_slope)
    return k_hr_m / slope


def _check_params(k_hr_m: float, beta: float) -> None:
    if not k_hr_m > 0.0:
        raise ValueError(f"k_hr_m must be positive, got {k_hr_m}")
    if not 0.0 < beta < 1.0:
        raise ValueError(f"beta must lie in (0, 1), got {beta}")
