"""Per-frame point subsampling (paper: 30k points per frame; supplement's sampling ablation).

Strategies, all without replacement and seeded by a ``torch.Generator``:

* ``uniform`` (the paper's default): every point equally likely.
* ``dynamic``: points of the 8 dynamic classes (``classes.DYNAMIC_TRAIN_IDS``) carry weight
  ``dynamic_factor`` (2, 5, 10 in the ablation), all others (unknown included) weight 1. Weighted
  sampling without replacement by Efraimidis-Spirakis keys ``u ** (1 / w)``: the top-n keys are a
  weighted draw, so while ``n`` is small against the cloud a dynamic point is ``factor`` times as
  likely to be picked as a static one.
* ``voxel``: uniform over occupied voxels (0.4 m, matching Occ3D): voxels are taken in a random
  order with one random point each; only when there are fewer voxels than requested points is a
  second point per voxel taken, and so on. Hence at most one point per voxel whenever the cloud
  occupies at least ``n`` voxels.

Fewer points than requested: all points are kept (no repeats). Query generation draws its fixed
number of queries with replacement from whatever is left, so the query count stays fixed anyway
and repeated points would only bias the cloud.
"""

from __future__ import annotations

from typing import Final, Literal

import torch
from jaxtyping import Float, Int
from torch import Tensor

from queryocc_pl.classes import DYNAMIC_TRAIN_IDS
from queryocc_pl.supervision.point_cloud import PointCloud

SamplingStrategy = Literal["uniform", "dynamic", "voxel"]
SAMPLING_STRATEGIES: Final[tuple[str, ...]] = ("uniform", "dynamic", "voxel")
DEFAULT_POINTS_PER_FRAME: Final[int] = 30_000
DEFAULT_VOXEL_SIZE_M: Final[float] = 0.4


def subsample_indices(
    cloud: PointCloud,
    n_points: int = DEFAULT_POINTS_PER_FRAME,
    strategy: SamplingStrategy = "uniform",
    dynamic_factor: float = 2.0,
    voxel_size_m: float = DEFAULT_VOXEL_SIZE_M,
    generator: torch.Generator | None = None,
) -> Int[Tensor, " sel"]:
    """Indices of the points to keep, ``k = min(n_points, len(cloud))``, in increasing order.

    Raises:
        ValueError: on an unknown strategy or non-positive ``n_points``, factor or voxel size.
    """
    if strategy not in SAMPLING_STRATEGIES:
        raise ValueError(
            f"subsample: strategy must be one of {SAMPLING_STRATEGIES}, got {strategy!r}"
        )
    if n_points < 1:
        raise ValueError(f"subsample: n_points must be >= 1, got {n_points}")
    p = len(cloud)
    device = cloud.points_ego.device
    if p <= n_points:
        return torch.arange(p, device=device)
    if strategy == "uniform":
        index = torch.randperm(p, generator=generator)[:n_points]
    elif strategy == "dynamic":
        if not dynamic_factor > 0:
            raise ValueError(f"subsample: dynamic_factor must be > 0, got {dynamic_factor}")
        index = weighted_indices(cloud.sem.cpu(), n_points, dynamic_factor, generator)
    else:
        if not voxel_size_m > 0:
            raise ValueError(f"subsample: voxel_size_m must be > 0, got {voxel_size_m}")
        index = voxel_indices(cloud.points_ego.cpu(), n_points, voxel_size_m, generator)
    # Increasing order via a mask: O(p) and cheaper than sorting the index on the CPU.
    keep = torch.zeros(p, dtype=torch.bool)
    keep[index] = True
    return keep.nonzero().squeeze(1).to(device)


def subsample(
    cloud: PointCloud,
    n_points: int = DEFAULT_POINTS_PER_FRAME,
    strategy: SamplingStrategy = "uniform",
    dynamic_factor: float = 2.0,
    voxel_size_m: float = DEFAULT_VOXEL_SIZE_M,
    generator: torch.Generator | None = None,
) -> PointCloud:
    """The sub-cloud chosen by :func:`subsample_indices`."""
    index = subsample_indices(cloud, n_points, strategy, dynamic_factor, voxel_size_m, generator)
    return cloud.select(index)


def weighted_indices(
    sem: Int[Tensor, " p"], n: int, dynamic_factor: float, generator: torch.Generator | None
) -> Int[Tensor, " sel"]:
    """``n`` indices of ``sem`` drawn without replacement, dynamic classes ``dynamic_factor``
    times as heavy (``n < p``; any order)."""
    dynamic_ids = torch.tensor(DYNAMIC_TRAIN_IDS)
    is_dynamic = torch.isin(sem, dynamic_ids)
    weight = torch.where(is_dynamic, dynamic_factor, 1.0)
    # Keys u^(1/w) in log space: log(u) / w; the n largest are a weighted draw without replacement.
    u = torch.rand(sem.shape[0], generator=generator).clamp_min_(torch.finfo(torch.float32).tiny)
    keys = u.log() / weight
    return keys.topk(n, sorted=False).indices


def voxel_indices(
    points_m: Float[Tensor, "p 3"], n: int, voxel_size_m: float, generator: torch.Generator | None
) -> Int[Tensor, " sel"]:
    """``n`` indices of ``points_m``, uniform over their voxels (``n < p``; any order)."""
    p = points_m.shape[0]
    cell = torch.floor(points_m / voxel_size_m).long()
    cell = cell - cell.amin(dim=0)
    extent = cell.amax(dim=0) + 1
    key = (cell[:, 0] * extent[1] + cell[:, 1]) * extent[2] + cell[:, 2]
    voxel_ids, voxel_of_point = torch.unique(key, return_inverse=True)
    n_voxels = voxel_ids.shape[0]
    # Shuffle the points, then group by voxel (stable): the first point of a group is a uniform
    # pick within its voxel, the second the next, ...: rank = position within the group.
    shuffled = torch.randperm(p, generator=generator)
    voxel_shuffled = voxel_of_point[shuffled]
    order = torch.sort(voxel_shuffled, stable=True).indices
    point_sorted = shuffled[order]
    voxel_sorted = voxel_shuffled[order]
    counts = torch.bincount(voxel_sorted, minlength=n_voxels)
    group_start = torch.cumsum(counts, 0) - counts
    rank = torch.arange(p) - group_start[voxel_sorted]
    # Voxels in a random order; all rank-0 points (one per voxel) precede all rank-1 points.
    voxel_priority = torch.randperm(n_voxels, generator=generator)[voxel_sorted]
    priority = rank * n_voxels + voxel_priority
    chosen = torch.topk(priority, n, largest=False, sorted=False).indices
    return point_sorted[chosen]
