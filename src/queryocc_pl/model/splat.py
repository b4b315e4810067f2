"""The BEV grid's cell convention and the splat: fast rank accumulation and a plain reference.

Cell convention (shared by the splat, the BEV's dynamic convolutions and the query decoder):
ego x, y in metres are mapped to unit coordinates ``u`` in [-1, 1] (contracted, paper eq. 2, or a
linear map of ``±range_m``); the square [-1, 1]^2 is covered
by ``grid_size`` x ``grid_size`` equal cells, cell ``i`` spanning ``[-1 + 2i/n, -1 + 2(i+1)/n)`` with
its centre at ``-1 + (2i + 1)/n``. That is exactly ``F.grid_sample(..., align_corners=False)``'s
convention, so the decoder samples the BEV with ``align_corners=False``. BEV tensors are
``(b, c, x, y)``: ego x runs along dim -2 (grid_sample's "height"), ego y along dim -1.

Points beyond the linear grid (``|x|`` or ``|y|`` outside ``[-range_m, range_m)``) are either
clamped into the border cells (``out_of_range="clamp"``, the paper's long-range row without
contraction: "far away features are mapped to the BEV boundary") or dropped (``"drop"``, the
original LSS and the paper's short-range rows). The contraction maps every finite point strictly
inside (-1, 1), so nothing is out of range there; height is not part of the grid (the lift drops
points outside ``z_range_m`` before the splat either way).

Splat (the LSS ``voxel_pooling`` sequence, without its Python-side bookkeeping):
quantise (``cell_index``) -> mask (invalid points go to one extra "trash" row, so no boolean
indexing and no host sync) -> rank (flat ``batch * X * Y + ix * Y + iy``) -> accumulate
(``index_add_``, whose backward is a gather: exact gradients) -> scatter (reshape to the grid).
LSS sorts the ranks to run a cumsum trick; ``index_add_`` needs no sort and avoids the
cumulative-sum round-off, so we skip it. Accumulation is always in float32 (bf16-autocast safe).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from queryocc_pl.geometry import contract, contraction_scale

#: what the splat does with points beyond a linear grid (``BEVGridSpec.out_of_range``)
OUT_OF_RANGE: tuple[str, ...] = ("clamp", "drop")


@dataclass(frozen=True)
class BEVGridSpec:
    """How ego x, y (metres) map onto the ``grid_size`` x ``grid_size`` BEV grid.

    Attributes:
        grid_size: cells along x and along y.
        contraction: use the paper's contraction; otherwise a linear map of ``±range_m``.
        k_hr_m, beta: contraction parameters.
        range_m: half extent of the linear map (contraction off).
        out_of_range: ``clamp`` splats points beyond the grid into its border cells, ``drop``
            leaves them out (:func:`splat_ranks`); only a linear grid has such points.
    """

    grid_size: int
    contraction: bool = True
    k_hr_m: float = 40.0
    beta: float = 0.8
    range_m: float = 40.0
    out_of_range: str = "clamp"

    def __post_init__(self) -> None:
        if self.grid_size < 1 or not self.range_m > 0:
            raise ValueError(
                f"BEVGridSpec: need grid_size >= 1 and range_m > 0, got {self.grid_size}, "
                f"{self.range_m}"
            )
        if self.out_of_range not in OUT_OF_RANGE:
            raise ValueError(
                f"lcs.out_of_range must be one of {OUT_OF_RANGE}, got {self.out_of_range!r}"
            )

    def to_unit(self, xy_m: Float[Tensor, "*batch"]) -> Float[Tensor, "*batch"]:
        """Metres (elementwise, e.g. ``(..., 2)``) to unit grid coordinates in [-1, 1] (a linear
        grid clamps farther coordinates to its border)."""
        if self.contraction:
            return contract(xy_m, self.k_hr_m, self.beta)
        return (xy_m / self.range_m).clamp(-1.0, 1.0)

    def in_range(self, xy_m: Float[Tensor, "*batch"]) -> Bool[Tensor, "*batch"]:
        """Elementwise: does the coordinate fall in a cell without clamping (``[-range_m,
        range_m)`` of a linear grid, the cells' half-open convention; all finite ones when
        contracted)?"""
        if self.contraction:
            return contract(xy_m, self.k_hr_m, self.beta).abs() < 1.0
        return (xy_m >= -self.range_m) & (xy_m < self.range_m)

    def cell_index(self, u: Float[Tensor, "*batch"]) -> Int[Tensor, "*batch"]:
        """Cell index along one axis of unit coordinates; the border cells absorb ``|u| >= 1``."""
        index = torch.floor((u + 1.0) * (0.5 * self.grid_size)).long()
        return index.clamp(0, self.grid_size - 1)

    def cell_centres_unit(self, device: torch.device | None = None) -> Float[Tensor, " side"]:
        """Unit coordinate of each cell centre along one axis."""
        i = torch.arange(self.grid_size, device=device, dtype=torch.float32)
        return -1.0 + (2.0 * i + 1.0) / self.grid_size

    def log_cell_size_m(self, device: torch.device | None = None) -> Float[Tensor, " side"]:
        """Natural log of the metric side length of each cell along one axis.

        Constant inside the high-resolution region; growing outside it when contracted.
        """
        unit_size = 2.0 / self.grid_size
        if not self.contraction:
            return torch.full((self.grid_size,), math.log(unit_size * self.range_m), device=device)
        u = self.cell_centres_unit(device)
        # Metres of the cell centre via the exact inverse; every centre lies strictly inside.
        abs_u = u.abs()
        inner = abs_u <= self.beta
        xy_m = (
            torch.where(
                inner,
                u / self.beta,
                torch.sign(u) * (1.0 - self.beta) / (1.0 - abs_u).clamp_min(1e-12),
            )
            * self.k_hr_m
        )
        return torch.log(contraction_scale(xy_m, self.k_hr_m, self.beta) * unit_size)

    @property
    def inner_cell_size_m(self) -> float:
        """Cell side length in the high-resolution region (0.16 m for the paper's 625 grid)."""
        extent = 2.0 * self.k_hr_m / self.beta if self.contraction else 2.0 * self.range_m
        return extent / self.grid_size


def splat_ranks(
    xy_m: Float[Tensor, "b p 2"], valid: Bool[Tensor, "b p"], grid: BEVGridSpec
) -> Int[Tensor, "b p"]:
    """Quantise, mask and rank: flat cell id ``batch * X * Y + ix * Y + iy`` of each point.

    Invalid points get the trash rank ``b * X * Y``, one past the last cell; so do points beyond
    the grid with ``grid.out_of_range == "drop"`` (with ``clamp`` they go to the border cells).
    """
    if grid.out_of_range == "drop":
        valid = valid & grid.in_range(xy_m).all(dim=-1)
    u = grid.to_unit(xy_m)
    ix = grid.cell_index(u[..., 0])
    iy = grid.cell_index(u[..., 1])
    n_cells = grid.grid_size * grid.grid_size
    batch = torch.arange(xy_m.shape[0], device=xy_m.device).unsqueeze(-1)
    rank = batch * n_cells + ix * grid.grid_size + iy
    return torch.where(valid, rank, torch.full_like(rank, xy_m.shape[0] * n_cells))


def splat_fast(
    features: Float[Tensor, "p c"], ranks: Int[Tensor, " p"], n_cells: int
) -> Float[Tensor, "cells c"]:
    """Sum ``features`` into ``n_cells`` rows by rank; ranks equal to ``n_cells`` are dropped.

    Args:
        features: one feature row per point (any float dtype; summed in float32).
        ranks: flat target cell per point in ``[0, n_cells]``; ``n_cells`` is the trash row.
        n_cells: number of output cells (``b * X * Y``).

    Returns:
        ``(n_cells, c)`` float32 sums.
    """
    out = features.new_zeros((n_cells + 1, features.shape[-1]), dtype=torch.float32)
    out = out.index_add(0, ranks, features.float())
    return out[:n_cells]


def splat_reference(
    features: Float[Tensor, "p c"], ranks: Int[Tensor, " p"], n_cells: int
) -> Float[Tensor, "cells c"]:
    """Plain dense splat: a one-hot (cells x points) matrix times the features. Tiny inputs only."""
    one_hot = (ranks.unsqueeze(0) == torch.arange(n_cells, device=ranks.device).unsqueeze(1)).to(
        torch.float32
    )
    return one_hot @ features.float()


def splat_to_grid(
    features: Float[Tensor, "b p c"],
    ranks: Int[Tensor, "b p"],
    grid_size: int,
    reference: bool = False,
) -> Float[Tensor, "b c x y"]:
    """Splat per-point features of a batch onto ``(b, c, X, Y)`` BEV grids (channels-last memory)."""
    b, _, c = features.shape
    n_cells = b * grid_size * grid_size
    splat = splat_reference if reference else splat_fast
    flat = splat(features.reshape(-1, c), ranks.reshape(-1), n_cells)  # (b*X*Y, c)
    return flat.view(b, grid_size, grid_size, c).permute(0, 3, 1, 2)  # (b, c, X, Y)
