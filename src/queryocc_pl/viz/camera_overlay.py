"""Occupancy drawn over a camera image: each occupied voxel centre painted in its class colour.

Voxel centres are projected with the input image's intrinsics and ``ego_SE3_cam``; where several
land on one pixel the nearest wins (a z-buffer), and the class colour is alpha-blended with the
image so the scene stays visible.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.classes import OCC3D_FREE_ID
from queryocc_pl.data.image_transform import IMAGENET_MEAN, IMAGENET_STD
from queryocc_pl.geometry import OCC3D_GRID, VoxelGrid, in_image, project, se3_apply, se3_inverse
from queryocc_pl.viz.palette import OCC3D_PALETTE

#: Points closer than this to the camera plane are not drawn (behind or at the lens).
MIN_DEPTH_M: Final[float] = 0.1


def denormalise_image(image: Tensor) -> np.ndarray:
    """``(3, h, w)`` ImageNet-normalised tensor -> ``(h, w, 3)`` uint8 RGB."""
    if image.ndim != 3 or image.shape[0] != 3:
        raise ValueError(f"denormalise_image: expected (3, h, w), got {tuple(image.shape)}")
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    rgb = (image.detach().float().cpu() * std + mean).clamp(0.0, 1.0)
    return (rgb.permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8)


def project_labels(
    labels: np.ndarray,
    intrinsics: np.ndarray,
    ego_SE3_cam: np.ndarray,
    height_px: int,
    width_px: int,
    grid: VoxelGrid = OCC3D_GRID,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel class and depth of the nearest occupied voxel centre.

    Args:
        labels: ``(X, Y, Z)`` Occ3D ids, 17 = free.
        intrinsics: ``(3, 3)`` of the image, px.
        ego_SE3_cam: ``(4, 4)`` camera -> ego.
        height_px, width_px: image size.
        grid: the labels' voxel grid.

    Returns:
        ``(h, w)`` int64 class ids (-1 where nothing projects) and ``(h, w)`` float32 depth [m]
        (inf where nothing projects).
    """
    occupied = labels != OCC3D_FREE_ID
    centres_ego = grid.centres()[torch.from_numpy(occupied)]  # (m, 3)
    classes = torch.from_numpy(labels[occupied].astype(np.int64))
    cam_SE3_ego = se3_inverse(torch.as_tensor(ego_SE3_cam, dtype=torch.float32))
    points_cam = se3_apply(cam_SE3_ego, centres_ego)
    uv_px, depth_m = project(points_cam, torch.as_tensor(intrinsics, dtype=torch.float32))
    keep = (depth_m > MIN_DEPTH_M) & in_image(uv_px, width_px, height_px)
    pixel = uv_px[keep].floor().long()
    flat = pixel[:, 1] * width_px + pixel[:, 0]
    depth = torch.full((height_px * width_px,), float("inf"))
    depth = depth.scatter_reduce(0, flat, depth_m[keep], reduce="amin", include_self=True)
    nearest = depth_m[keep] <= depth[flat]
    cls = torch.full((height_px * width_px,), -1, dtype=torch.long)
    cls[flat[nearest]] = classes[keep][nearest]  # ties at equal depth: any of them
    return cls.view(height_px, width_px).numpy(), depth.view(height_px, width_px).numpy()


def camera_overlay(
    image: np.ndarray,
    labels: np.ndarray,
    intrinsics: np.ndarray,
    ego_SE3_cam: np.ndarray,
    alpha: float = 0.6,
    grid: VoxelGrid = OCC3D_GRID,
) -> np.ndarray:
    """``(h, w, 3)`` uint8: ``image`` with the occupied voxels of ``labels`` painted over it."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"camera_overlay: image must be (h, w, 3) uint8, got {image.shape} {image.dtype}"
        )
    h, w = image.shape[:2]
    cls, _ = project_labels(labels, intrinsics, ego_SE3_cam, h, w, grid)
    out = image.astype(np.float32)
    hit = cls >= 0
    out[hit] = (1.0 - alpha) * out[hit] + alpha * OCC3D_PALETTE[cls[hit]].astype(np.float32)
    return out.round().astype(np.uint8)
