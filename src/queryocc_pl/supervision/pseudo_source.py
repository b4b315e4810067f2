"""Camera-only supervision: pseudo point clouds lifted from metric depth maps (paper sec. 3.2).

Each pixel with a valid depth is lifted at its centre ``(u + 0.5, v + 0.5)`` with the depth
map's own intrinsics (``geometry.scale_crop_intrinsics`` when the map is stored at a lower
resolution than the image), moved to the ego frame with ``ego_SE3_cam``, and takes the camera
centre as its ray origin. Semantic pseudo-labels (GroundedSAM, 255 = unknown) and VFM features
are read at the same pixel, whatever their own resolution.

Depth is z-depth along the optical axis (Metric3D and the cache store it this way).

:func:`lift_pixels` is that lift, once, in NumPy over raster pixel indices: the training path's
pseudo-point source (:mod:`.pseudo_points`, ~84 calls per sample, where the per-call overhead of
small torch ops would dominate) and :func:`lift_depth_map` (a whole map) both call it.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import numpy as np
import torch
from jaxtyping import Float, Float32, Integer
from torch import Tensor

from queryocc_pl.supervision.image_sampling import (
    as_tensor,
    sample_features,
    sample_nearest,
    semantic_ids_from_map,
)
from queryocc_pl.supervision.pixel_draw import normalised_coords
from queryocc_pl.supervision.point_cloud import PointCloud

ArrayLike = Tensor | np.ndarray


class LiftedPixels(NamedTuple):
    """Pixels of one camera's map lifted to the ego frame (:func:`lift_pixels`).

    Attributes:
        points_ego: ``(p, 3)`` float32 points in the ego frame, metres.
        origin_ego: ``(3,)`` float32 the camera centre in the ego frame (every ray's origin), m.
        uv_px: ``(p, 2)`` float32 the pixel centres ``(u + 0.5, v + 0.5)`` in the map, px.
    """

    points_ego: Float32[np.ndarray, "p 3"]
    origin_ego: Float32[np.ndarray, "3"]
    uv_px: Float32[np.ndarray, "p 2"]


def lift_pixels(
    pixel: Integer[np.ndarray, " p"],
    map_hw: tuple[int, int],
    z_m: Float32[np.ndarray, " p"],
    intrinsics: Float[Tensor, "3 3"],
    ego_SE3_cam: Float[Tensor, "4 4"],
) -> LiftedPixels:
    """The pinhole lift: pixel centres at z-depth ``z_m``, camera -> ego.

    Args:
        pixel: ``(p,)`` raster indices ``row * w + col`` into a map of ``map_hw``.
        map_hw: ``(h, w)`` of the map, px.
        z_m: ``(p,)`` z-depth along the optical axis, metres.
        intrinsics: ``(3, 3)`` pinhole intrinsics of the map's resolution (``K[2] = (0, 0, 1)``),
            px, on the CPU.
        ego_SE3_cam: ``(4, 4)`` camera -> ego, on the CPU.

    Returns:
        The points, the camera centre and the pixel centres, float32.
    """
    row, col, x_n, y_n = normalised_coords(pixel, map_hw, intrinsics.numpy())
    uv_px = np.stack([col + 0.5, row + 0.5], axis=1).astype(np.float32)
    pose = ego_SE3_cam.numpy().astype(np.float32)
    points_cam = np.stack([x_n * z_m, y_n * z_m, z_m], axis=1)
    return LiftedPixels(points_cam @ pose[:3, :3].T + pose[:3, 3], pose[:3, 3], uv_px)


def lift_depth_map(
    depth_m: ArrayLike,
    intrinsics: Float[Tensor, "3 3"],
    ego_SE3_cam: Float[Tensor, "4 4"],
    time_s: float = 0.0,
    semantics: ArrayLike | None = None,
    vfm: ArrayLike | None = None,
    pixel_stride: int = 1,
    max_points: int | None = None,
    min_depth_m: float = 0.0,
    max_depth_m: float = math.inf,
    vfm_mode: Literal["bilinear", "nearest"] = "bilinear",
    generator: torch.Generator | None = None,
) -> PointCloud:
    """Lift one camera's depth map to a labelled point cloud in the ego frame.

    Args:
        depth_m: ``(h, w)`` z-depth in metres (float16 from the cache is fine); pixels with depth
            ``<= min_depth_m`` (0 = none), ``> max_depth_m`` or non-finite are skipped.
        intrinsics: ``(3, 3)`` pinhole intrinsics of the depth map's resolution, px.
        ego_SE3_cam: ``(4, 4)`` camera -> ego.
        time_s: capture time given to every point (relative; see ``point_cloud``).
        semantics: ``(h_s, w_s)`` uint8 trained ids with 255 = unknown (-> -1), any resolution.
        vfm: ``(h_v, w_v, d)`` features, usually at a lower resolution; sampled with ``vfm_mode``.
        pixel_stride: keep every ``pixel_stride``-th row and column (the pixel centres of the
            kept grid, starting at row/column 0).
        max_points: after the stride, keep at most this many valid pixels, drawn uniformly
            without replacement with ``generator``.
        min_depth_m, max_depth_m: valid depth range, ``(min, max]``.
        vfm_mode: ``"bilinear"`` (default) or ``"nearest"``.
        generator: randomness for ``max_points``.

    Returns:
        A :class:`PointCloud` in the ego frame: ``sem`` all -1 without ``semantics``; ``vfm``
        only with ``vfm``.

    Raises:
        ValueError: on wrong shapes/dtypes (named by argument) or a non-positive stride.
    """
    depth = as_tensor("lift_depth_map: depth_m", depth_m, 2).float()
    h, w = depth.shape
    _check_matrix("lift_depth_map: intrinsics", intrinsics, 3)
    _check_matrix("lift_depth_map: ego_SE3_cam", ego_SE3_cam, 4)
    if pixel_stride < 1:
        raise ValueError(f"lift_depth_map: pixel_stride must be >= 1, got {pixel_stride}")
    device = depth.device
    rows = torch.arange(0, h, pixel_stride, device=device)
    cols = torch.arange(0, w, pixel_stride, device=device)
    depth_grid = depth[rows][:, cols]
    valid = torch.isfinite(depth_grid) & (depth_grid > min_depth_m) & (depth_grid <= max_depth_m)
    row_idx, col_idx = valid.nonzero(as_tuple=True)
    if max_points is not None and row_idx.numel() > max_points:
        keep = torch.randperm(row_idx.numel(), generator=generator, device="cpu")[:max_points]
        keep = keep.sort().values.to(device)  # keep raster order: deterministic, cache friendly
        row_idx, col_idx = row_idx[keep], col_idx[keep]
    z_m = depth_grid[row_idx, col_idx]
    pixel = rows[row_idx] * w + cols[col_idx]
    lifted = lift_pixels(
        pixel.cpu().numpy(),
        (h, w),
        z_m.cpu().numpy(),
        intrinsics.detach().float().cpu(),
        ego_SE3_cam.detach().float().cpu(),
    )
    points_ego = torch.from_numpy(lifted.points_ego).to(device)
    origins_ego = torch.from_numpy(lifted.origin_ego).to(device).expand_as(points_ego).contiguous()
    uv_px = torch.from_numpy(lifted.uv_px).to(device)

    if semantics is None:
        sem = torch.full((z_m.numel(),), -1, dtype=torch.int64, device=device)
    else:
        sem_map = semantic_ids_from_map("lift_depth_map: semantics", semantics).to(device)
        sem = sample_nearest(sem_map, uv_px, (h, w))
    vfm_points = None
    if vfm is not None:
        vfm_map = as_tensor("lift_depth_map: vfm", vfm, 3).to(device)
        vfm_points = sample_features(vfm_map, uv_px, (h, w), vfm_mode)
    return PointCloud(
        points_ego=points_ego,
        origins_ego=origins_ego,
        time_s=torch.full((z_m.numel(),), float(time_s), device=device),
        sem=sem,
        vfm=vfm_points,
    )


def _check_matrix(name: str, value: object, size: int) -> None:
    if not isinstance(value, Tensor) or tuple(value.shape) != (size, size):
        shape = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
        raise ValueError(f"{name}: expected a ({size}, {size}) tensor, got {shape}")
