"""Bird's-eye pictures: the semantic top view of an Occ3D grid, query targets, side-by-side panels.

Picture orientation (all BEV pictures of the project): ego +x (forward) points up, ego +y (left)
points left, so the picture reads like a map seen from above the car. A grid indexed
``[x, y]`` with x and y increasing therefore becomes ``grid[::-1, ::-1]``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.classes import OCC3D_FREE_ID, TRAIN_TO_OCC3D
from queryocc_pl.geometry import OCC3D_GRID, VoxelGrid
from queryocc_pl.viz.palette import colourise


def bev_to_picture(grid_xy: np.ndarray) -> np.ndarray:
    """``(X, Y, ...)`` array indexed by ego x, y -> picture rows/columns (x up, y left)."""
    return np.ascontiguousarray(grid_xy[::-1, ::-1])


def top_labels(labels: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """The class seen from above in each column: the highest non-free voxel.

    Args:
        labels: ``(X, Y, Z)`` Occ3D ids (17 = free), z increasing upwards.
        mask: optional ``(X, Y, Z)`` bool; voxels outside it count as free (e.g. ``mask_camera``).

    Returns:
        ``(X, Y)`` uint8 ids, 17 where the whole column is free.
    """
    labels = np.asarray(labels)
    if labels.ndim != 3:
        raise ValueError(f"top_labels: expected (X, Y, Z) labels, got shape {labels.shape}")
    occupied = labels != OCC3D_FREE_ID
    if mask is not None:
        if mask.shape != labels.shape:
            raise ValueError(f"top_labels: mask shape {mask.shape} != labels shape {labels.shape}")
        occupied &= mask.astype(bool)
    z = labels.shape[2]
    # index of the highest occupied voxel: argmax over the z-reversed column finds the first hit
    top = z - 1 - np.argmax(occupied[:, :, ::-1], axis=2)
    out = np.take_along_axis(labels, top[..., None], axis=2)[..., 0].astype(np.uint8)
    out[~occupied.any(axis=2)] = OCC3D_FREE_ID
    return out


def semantic_top_view(labels: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """``(X, Y)`` RGB uint8 top view of ``(X, Y, Z)`` Occ3D labels (x up, y left)."""
    return bev_to_picture(colourise(top_labels(labels, mask)))


def query_targets_top_view(
    queries: Tensor, occ: Tensor, sem: Tensor, grid: VoxelGrid = OCC3D_GRID
) -> np.ndarray:
    """Top view of a sample's training targets: occupied queries coloured by their class.

    Args:
        queries: ``(q, 4)`` x, y, z [m] in ego t0 and t [s].
        occ: ``(q,)`` 1 occupied / 0 free.
        sem: ``(q,)`` trained class ids 0..14, -1 unknown (drawn as Occ3D "others", black).
        grid: the voxel grid whose x, y cells are the picture's pixels.

    Returns:
        ``(X, Y, 3)`` uint8 RGB; of several queries in a cell, the highest one wins.
    """
    train_to_occ3d = torch.tensor([*TRAIN_TO_OCC3D, 0], dtype=torch.long)  # -1 -> others
    keep = occ > 0.5
    points = queries[keep, :3].detach().cpu().double()
    classes = train_to_occ3d[sem[keep].detach().cpu().long()]
    lower = torch.tensor(grid.lower_m, dtype=torch.float64)
    size = grid.voxel_size_m
    ij = torch.floor((points[:, :2] - lower[:2]) / size).long()
    nx, ny = grid.shape[0], grid.shape[1]
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
    ij, z, classes = ij[inside], points[inside, 2], classes[inside]
    cells = torch.full((nx, ny), OCC3D_FREE_ID, dtype=torch.long)
    # rank queries by height; per cell keep the highest rank (index_put with duplicate indices
    # has no defined winner, scatter_reduce "amax" has)
    order = torch.argsort(z, stable=True)
    flat = ij[order, 0] * ny + ij[order, 1]
    rank = torch.arange(flat.numel())
    best = torch.full((nx * ny,), -1, dtype=torch.long).scatter_reduce(
        0, flat, rank, reduce="amax", include_self=True
    )
    hit = best >= 0
    cells.view(-1)[hit] = classes[order][best[hit]]
    return bev_to_picture(colourise(cells.numpy()))


def resize_nearest(picture: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize of an ``(h, w[, c])`` picture (keeps label colours crisp)."""
    rows = (np.arange(height) * picture.shape[0] // height).clip(0, picture.shape[0] - 1)
    cols = (np.arange(width) * picture.shape[1] // width).clip(0, picture.shape[1] - 1)
    return np.ascontiguousarray(picture[rows][:, cols])


def side_by_side(pictures: list[np.ndarray], size_px: int = 200, gap_px: int = 4) -> np.ndarray:
    """Panels resized to ``size_px`` squares, left to right, separated by grey gaps."""
    if not pictures:
        raise ValueError("side_by_side: no pictures")
    panels = [resize_nearest(p, size_px, size_px) for p in pictures]
    gap = np.full((size_px, gap_px, 3), 128, dtype=np.uint8)
    parts: list[np.ndarray] = []
    for i, panel in enumerate(panels):
        if i:
            parts.append(gap)
        parts.append(panel)
    return np.concatenate(parts, axis=1)
