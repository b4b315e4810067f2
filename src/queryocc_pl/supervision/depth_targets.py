"""Per-camera depth targets at the feature stride, for the categorical depth head (supplement).

The depth head predicts one distribution per feature cell (stride 16 of the network input), so
its target is one depth per cell, 0 where none:

* :func:`depth_targets` projects a point cloud (the frame's lidar, or its pseudo cloud) into the
  network input cameras and keeps the *nearest* depth per cell (``scatter_reduce("amin")``): the
  surface the camera sees first is the one the lifted features should land on.
* :func:`map_depth_targets` gives the same result for depth maps of the input cameras
  themselves (the pseudo depth of the input frame: same poses, intrinsics scaled/cropped) without
  lifting: a map pixel's cell follows from the two intrinsics alone, so every pixel of the maps
  counts, at the cost of a min-pooling.
* :func:`pool_depth_map` pools a dense depth map already aligned with the cells: ``"min"`` (the
  same rule as above) or ``"median"`` (robust to flying pixels at depth edges, the lower median
  of the valid pixels). A dense map at another resolution or crop than the network input is
  best lifted with ``pseudo_source.lift_depth_map`` and projected with :func:`depth_targets`.

Depth is z-depth along the optical axis, like the bins of ``geometry.depth_bins``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final, Literal

import numpy as np
import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor

from queryocc_pl.geometry import in_image, project, se3_apply, se3_inverse
from queryocc_pl.geometry.strides import DEFAULT_FEATURE_STRIDE

#: Points nearer than this to the camera give no target (behind, or on the lens).
MIN_TARGET_DEPTH_M: Final[float] = 0.1


def feature_hw(image_hw: tuple[int, int], stride: int) -> tuple[int, int]:
    """``(H / stride, W / stride)``; raises unless both divide (the encoder's stride-16 map)."""
    h, w = image_hw
    if stride < 1 or h % stride or w % stride:
        raise ValueError(
            f"depth targets: image size {image_hw} is not divisible by stride {stride}"
        )
    return h // stride, w // stride


def depth_targets(
    points_ego: Float[Tensor, "p 3"],
    ego_SE3_cam: Float[Tensor, "n_cams 4 4"],
    intrinsics: Float[Tensor, "n_cams 3 3"],
    image_hw: tuple[int, int],
    stride: int = DEFAULT_FEATURE_STRIDE,
    min_depth_m: float = MIN_TARGET_DEPTH_M,
) -> Float[Tensor, "n_cams h w"]:
    """Nearest projected depth per feature cell and camera, 0 where no point projects.

    Args:
        points_ego: ``(p, 3)`` points in the ego frame the cameras are given in, metres.
        ego_SE3_cam: ``(n, 4, 4)`` camera -> ego.
        intrinsics: ``(n, 3, 3)`` of the network input images (after resize/crop), px.
        image_hw: ``(H, W)`` of the network input, divisible by ``stride``.
        stride: feature stride.
        min_depth_m: smaller depths are ignored.

    Returns:
        ``(n, H / stride, W / stride)`` float32 depth in metres, 0 = none.
    """
    hf, wf = feature_hw(image_hw, stride)
    n = ego_SE3_cam.shape[0]
    if tuple(ego_SE3_cam.shape) != (n, 4, 4) or tuple(intrinsics.shape) != (n, 3, 3):
        raise ValueError(
            "depth_targets: expected ego_SE3_cam (n, 4, 4) and intrinsics (n, 3, 3), got "
            f"{tuple(ego_SE3_cam.shape)} and {tuple(intrinsics.shape)}"
        )
    if points_ego.ndim != 2 or points_ego.shape[1] != 3:
        raise ValueError(f"depth_targets: points_ego must be (p, 3), got {tuple(points_ego.shape)}")
    device = points_ego.device
    points = points_ego.float()
    cam_SE3_ego = se3_inverse(ego_SE3_cam.float().to(device))
    points_cam = se3_apply(cam_SE3_ego, points.unsqueeze(0).expand(n, -1, 3))
    uv_px, depth_m = project(points_cam, intrinsics.float().to(device))
    valid = (depth_m > min_depth_m) & in_image(uv_px, image_hw[1], image_hw[0])
    cell_col = (uv_px[..., 0] / stride).floor().long().clamp(0, wf - 1)
    cell_row = (uv_px[..., 1] / stride).floor().long().clamp(0, hf - 1)
    camera = torch.arange(n, device=device).unsqueeze(1)
    cell = (camera * hf + cell_row) * wf + cell_col
    nearest = torch.full((n * hf * wf,), float("inf"), device=device)
    nearest.scatter_reduce_(0, cell[valid], depth_m[valid], reduce="amin", include_self=True)
    nearest = torch.where(torch.isinf(nearest), torch.zeros_like(nearest), nearest)
    return nearest.view(n, hf, wf)


def _cells(
    n_px: int, f_map: float, c_map: float, f_in: float, c_in: float, size_in: int, stride: int
) -> np.ndarray:
    """The input cell (-1: outside the input image) of each map pixel centre along one axis."""
    position = (np.arange(n_px, dtype=np.float64) + 0.5 - c_map) * (f_in / f_map) + c_in
    cell = np.floor(position / stride).astype(np.int64)
    cell[(position < 0) | (position >= size_in)] = -1
    return cell


def _block_min(
    values: np.ndarray, cell: np.ndarray, axis: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Min of ``values`` over the runs of equal ``cell`` (>= 0, non-decreasing) along ``axis``;
    the reduced array, the cell of each run and the runs' ``[start, end)`` indices ``(runs, 2)``."""
    inside = np.flatnonzero(cell >= 0)  # one contiguous run: the mapping is monotonic
    if inside.size == 0:
        empty = np.empty((0,), dtype=np.int64)
        return np.empty((0,), dtype=values.dtype), empty, empty.reshape(0, 2)
    first, last = int(inside[0]), int(inside[-1]) + 1
    cells = cell[first:last]
    starts = np.flatnonzero(np.diff(cells, prepend=-2))
    part = values[first:last] if axis == 0 else values[:, first:last]
    bounds = np.stack([starts + first, np.append(starts[1:], last - first) + first], axis=1)
    return np.minimum.reduceat(part, starts, axis=axis), cells[starts], bounds


def _squared_range(
    bounds: np.ndarray, focal: float, centre: float
) -> tuple[np.ndarray, np.ndarray]:
    """Min and max over each run of pixel centres of the squared normalised coordinate
    ``((i + 0.5 - centre) / focal) ** 2``."""
    lo = (bounds[:, 0] + 0.5 - centre) / focal
    hi = (bounds[:, 1] - 0.5 - centre) / focal
    smallest = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(lo * lo, hi * hi))
    return smallest, np.maximum(lo * lo, hi * hi)


def _drop_beyond_range(
    pooled: np.ndarray,
    depth: np.ndarray,
    row_bounds: np.ndarray,
    col_bounds: np.ndarray,
    k: np.ndarray,
    min_depth_m: float,
    max_range_m: float,
) -> np.ndarray:
    """The pooled nearest depths with pixels whose ray is longer than ``max_range_m`` left out.

    A cell's nearest depth ``z`` already decides it unless the range boundary crosses the cell:
    with ``f`` the ray length per metre of z-depth (``sqrt(1 + x_n^2 + y_n^2)``, bounded over the
    cell), ``z f_max <= R`` keeps ``z`` (its pixel is within range) and ``z f_min > R`` puts every
    pixel beyond range (all are at least ``z`` deep). Only the cells in between are recomputed
    from their pixels, so a far range costs nothing on most frames.
    """
    y_min, y_max = _squared_range(row_bounds, k[1, 1], k[1, 2])
    x_min, x_max = _squared_range(col_bounds, k[0, 0], k[0, 2])
    f_min = np.sqrt(1.0 + y_min[:, None] + x_min[None, :])
    f_max = np.sqrt(1.0 + y_max[:, None] + x_max[None, :])
    out = pooled.copy()
    out[pooled * f_min > max_range_m] = np.inf
    ambiguous = np.argwhere((pooled * f_min <= max_range_m) & (pooled * f_max > max_range_m))
    for i, j in ambiguous:
        (r0, r1), (c0, c1) = row_bounds[i], col_bounds[j]
        z = depth[r0:r1, c0:c1].astype(np.float64)
        y_n = (np.arange(r0, r1) + 0.5 - k[1, 2]) / k[1, 1]
        x_n = (np.arange(c0, c1) + 0.5 - k[0, 2]) / k[0, 0]
        ray_m = z * np.sqrt(1.0 + y_n[:, None] ** 2 + x_n[None, :] ** 2)
        keep = np.isfinite(z) & (z > min_depth_m) & (ray_m <= max_range_m)
        out[i, j] = z[keep].min() if keep.any() else np.inf
    return out


def map_depth_targets(
    depth_maps: Sequence[np.ndarray | None],
    map_intrinsics: Float[Tensor, "n_cams 3 3"],
    intrinsics: Float[Tensor, "n_cams 3 3"],
    image_hw: tuple[int, int],
    stride: int = DEFAULT_FEATURE_STRIDE,
    min_depth_m: float = MIN_TARGET_DEPTH_M,
    max_range_m: float | None = None,
) -> Float[Tensor, "n_cams h w"]:
    """:func:`depth_targets` of every pixel of the input cameras' own depth maps.

    Args:
        depth_maps: per input camera its ``(h_c, w_c)`` z-depth map (metres, 0 / non-finite =
            none; any resolution) taken by that very camera, or None (no target).
        map_intrinsics: ``(n, 3, 3)`` of each map's resolution, px.
        intrinsics: ``(n, 3, 3)`` of the network input images (after resize/crop), px.
        image_hw, stride, min_depth_m: as :func:`depth_targets`.
        max_range_m: pixels whose ray (camera centre to point) is longer give no target.

    Returns:
        ``(n, H / stride, W / stride)`` float32, the nearest depth per cell, 0 = none; equal to
        lifting every pixel and projecting it with :func:`depth_targets`.
    """
    hf, wf = feature_hw(image_hw, stride)
    n = len(depth_maps)
    out = np.zeros((n, hf, wf), dtype=np.float32)
    k_map = map_intrinsics.double().numpy()
    k_in = intrinsics.double().numpy()
    for c, depth in enumerate(depth_maps):
        if depth is None:
            continue
        if k_map[c, 0, 1] != 0 or k_in[c, 0, 1] != 0:
            raise ValueError("map_depth_targets: intrinsics with skew; use depth_targets")
        # map rows follow K's row 1 (fy, cy), map columns its row 0 (fx, cx)
        rows, cols = (
            _cells(
                depth.shape[axis],
                k_map[c, i, i],
                k_map[c, i, 2],
                k_in[c, i, i],
                k_in[c, i, 2],
                image_hw[axis],
                stride,
            )
            for axis, i in ((0, 1), (1, 0))
        )
        if depth.dtype == np.float16:  # the cache's maps: min over order-keeping integer keys
            keys, offset, limit = _float16_keys(depth, min_depth_m)
            masked = keys
        else:
            z = depth.astype(np.float32, copy=False)
            masked = np.where(np.isfinite(z) & (z > min_depth_m), z, np.float32(np.inf))
        by_row, row_cells, row_bounds = _block_min(masked, rows, axis=0)
        if row_cells.size == 0:
            continue
        pooled, col_cells, col_bounds = _block_min(by_row, cols, axis=1)
        if col_cells.size == 0:
            continue
        if depth.dtype == np.float16:
            none = pooled >= limit
            pooled = (pooled + offset).view(np.float16).astype(np.float32)
            pooled[none] = np.inf
        if max_range_m is not None:
            pooled = _drop_beyond_range(
                pooled, depth, row_bounds, col_bounds, k_map[c], min_depth_m, max_range_m
            )
        out[c][np.ix_(row_cells, col_cells)] = pooled
    out[np.isinf(out)] = 0.0
    return torch.from_numpy(out)


def _float16_keys(depth: np.ndarray, min_depth_m: float) -> tuple[np.ndarray, np.uint16, int]:
    """uint16 keys of a float16 map whose order is the depth order for valid depths (finite,
    ``> min_depth_m``) and above every valid key for all others (0, small, negative, inf, NaN):
    the bit patterns of positive float16 are ordered like their values, and subtracting (with
    wrap-around) the pattern just above the threshold sends everything at or below it to the
    top. One integer pass instead of a float conversion, a mask and a select (4x faster).

    Returns:
        The keys, the offset that undoes them (``(key + offset).view(float16)``) and the first
        key that is no valid depth (+inf's).
    """
    threshold = np.float16(min_depth_m)
    if float(threshold) > min_depth_m:
        threshold = np.nextafter(threshold, np.float16(0))
    offset = np.uint16(int(threshold.view(np.uint16)) + 1)
    keys = depth.view(np.uint16) - offset  # wraps
    return keys, offset, 0x7C00 - int(offset)


def pool_depth_map(
    depth_m: Float[Tensor, "n_cams H W"],
    out_hw: tuple[int, int],
    reduction: Literal["min", "median"] = "min",
) -> Float[Tensor, "n_cams h w"]:
    """Pool dense depth maps (0 or non-finite = no depth) to ``out_hw`` cells of valid pixels.

    Args:
        depth_m: ``(n, h, w)`` z-depth in metres, aligned with the network input (same crop).
        out_hw: ``(hf, wf)``; ``h`` and ``w`` must be multiples of it.
        reduction: ``"min"`` nearest valid depth, or ``"median"`` lower median of valid depths.

    Returns:
        ``(n, hf, wf)`` float32, 0 where a cell holds no valid pixel.
    """
    if depth_m.ndim != 3:
        raise ValueError(f"pool_depth_map: depth_m must be (n, h, w), got {tuple(depth_m.shape)}")
    n, h, w = depth_m.shape
    hf, wf = out_hw
    if h % hf or w % wf:
        raise ValueError(f"pool_depth_map: depth size {(h, w)} is not a multiple of {out_hw}")
    sy, sx = h // hf, w // wf
    depth = depth_m.float()
    valid = torch.isfinite(depth) & (depth > 0)
    if reduction == "min":
        masked = torch.where(valid, depth, torch.full_like(depth, float("inf")))
        pooled = -F.max_pool2d(-masked.unsqueeze(1), (sy, sx), stride=(sy, sx)).squeeze(1)
        return torch.where(torch.isinf(pooled), torch.zeros_like(pooled), pooled)
    if reduction != "median":
        raise ValueError(f"pool_depth_map: reduction must be 'min' or 'median', got {reduction!r}")
    masked = torch.where(valid, depth, torch.full_like(depth, float("nan")))
    cells = masked.view(n, hf, sy, wf, sx).permute(0, 1, 3, 2, 4).reshape(n, hf, wf, sy * sx)
    pooled = cells.nanmedian(dim=-1).values
    return torch.nan_to_num(pooled, nan=0.0)
