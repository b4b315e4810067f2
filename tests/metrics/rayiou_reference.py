"""An independent, plain NumPy/Python RayIoU reference: one ray at a time, from the protocol text.

Nothing here is shared with ``queryocc_pl.metrics``: rays, voxel conversion, the DDA walk and the
counting are written again, slowly and literally, so the vectorised torch code can be checked
against it integer for integer.
"""

from __future__ import annotations

import math

import numpy as np

FREE = 17
NUM_LABELS = 18
THRESHOLDS_M = (1.0, 2.0, 4.0)
LOWER_M = np.array([-40.0, -40.0, -1.0], dtype=np.float32)
VOXEL_M = np.float32(0.4)
MAX_STEP = 1000


def ref_ray_directions() -> np.ndarray:
    """(14040, 3) float32: pitches -(pi/2 - atan(k+1)), extended by the last step to >= 0.21."""
    pitches = []
    for k in range(10):
        pitches.append(-(math.pi / 2 - math.atan(k + 1)))
    while pitches[-1] < 0.21:
        pitches.append(pitches[-1] + (pitches[-1] - pitches[-2]))
    out = []
    for p in pitches:
        for a_deg in np.arange(0, 360, 1):
            a = np.deg2rad(a_deg)
            out.append((np.cos(p) * np.cos(a), np.cos(p) * np.sin(a), np.sin(p)))
    return np.array(out, dtype=np.float32)


def ref_to_voxels(origin_m: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origin and end point in voxel units, float32; the arithmetic is float64.

    The protocol's origins are float64 numpy arrays, so whatever dtype a caller holds them in,
    they are float64 here, and numpy promotes the float32 direction, corner and voxel size.
    """
    origin_m = np.asarray(origin_m, dtype=np.float64)
    end_m = direction.astype(np.float32) + origin_m
    origin_v = ((origin_m - LOWER_M) / np.array([VOXEL_M] * 3)).astype(np.float32)
    end_v = ((end_m - LOWER_M) / np.array([VOXEL_M] * 3)).astype(np.float32)
    return origin_v, end_v


def ref_walk(occupied: np.ndarray, origin_v: np.ndarray, end_v: np.ndarray):
    """One Amanatides-Woo walk. Returns (exit distance in voxels or -1, (ix, iy, iz))."""
    nx, ny, nz = occupied.shape
    xo, yo, zo = (float(v) for v in origin_v)
    xe, ye, ze = (float(v) for v in end_v)
    vx, vy, vz = int(xo), int(yo), int(zo)
    rx, ry, rz = xe - xo, ye - yo, ze - zo
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    dx, dy, dz = rx / n, ry / n, rz / n
    sx = 1 if dx >= 0 else -1
    sy = 1 if dy >= 0 else -1
    sz = 1 if dz >= 0 else -1
    tmx = (vx + (1 if sx > 0 else 0) - xo) / dx if dx != 0 else math.inf
    tmy = (vy + (1 if sy > 0 else 0) - yo) / dy if dy != 0 else math.inf
    tmz = (vz + (1 if sz > 0 else 0) - zo) / dz if dz != 0 else math.inf
    tdx = sx / dx if dx != 0 else math.inf
    tdy = sy / dy if dy != 0 else math.inf
    tdz = sz / dz if dz != 0 else math.inf
    path = []
    dists = []
    was_inside = False
    step = 0
    while True:
        inside = 0 <= vx < nx and 0 <= vy < ny and 0 <= vz < nz
        if inside:
            was_inside = True
            voxel = (vx, vy, vz)
        elif was_inside:
            break
        if tmx < tmy:
            if tmx < tmz:
                d = tmx
                vx += sx
                tmx += tdx
            else:
                d = tmz
                vz += sz
                tmz += tdz
        else:
            if tmy < tmz:
                d = tmy
                vy += sy
                tmy += tdy
            else:
                d = tmz
                vz += sz
                tmz += tdz
        if inside:
            path.append(voxel)
            dists.append(d)
            if occupied[voxel]:
                break  # the first occupied voxel decides; later ones are never read
        step += 1
        if step > MAX_STEP:
            break
    if not path:
        return -1.0, (0, 0, 0)
    for voxel, d in zip(path, dists, strict=False):
        if occupied[voxel]:
            return d, voxel
    return dists[-1], path[-1]


def ref_cast(labels: np.ndarray, origin_m: np.ndarray, direction: np.ndarray):
    """(label, distance in metres as float32) of one ray through one label grid."""
    origin_v, end_v = ref_to_voxels(origin_m, direction)
    d_v, voxel = ref_walk(labels != FREE, origin_v, end_v)
    distance_m = np.array([d_v], dtype=np.float32) * np.array([VOXEL_M])
    return int(labels[voxel]), distance_m[0]


def ref_rayiou_counts(pred, gt, origins, directions):
    """Counts over samples: gt_cnt (18,), pred_cnt (18,), tp (3, 18), all int64.

    Args:
        pred, gt: lists of (200, 200, 16) integer label arrays.
        origins: list of (k, 3) arrays, metres.
        directions: (r, 3) float32 ray directions.
    """
    gt_cnt = np.zeros(NUM_LABELS, dtype=np.int64)
    pred_cnt = np.zeros(NUM_LABELS, dtype=np.int64)
    tp = np.zeros((len(THRESHOLDS_M), NUM_LABELS), dtype=np.int64)
    for p_grid, g_grid, sample_origins in zip(pred, gt, origins, strict=False):
        for origin in sample_origins:
            for direction in directions:
                g_label, g_dist = ref_cast(g_grid, origin, direction)
                if g_label == FREE:
                    continue
                p_label, p_dist = ref_cast(p_grid, origin, direction)
                gt_cnt[g_label] += 1
                pred_cnt[p_label] += 1
                if p_label == g_label:
                    for j, tau in enumerate(THRESHOLDS_M):
                        if abs(np.float32(p_dist) - np.float32(g_dist)) < tau:
                            tp[j, g_label] += 1
    return gt_cnt, pred_cnt, tp


def ref_rayiou(gt_cnt, pred_cnt, tp, eval_classes=tuple(range(17))):
    """(per-class IoU (3, 17), RayIoU@tau (3,), RayIoU) from counts, NaN where 0/0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = tp / (gt_cnt[None, :] + pred_cnt[None, :] - tp)
    iou = iou[:, :17]
    per_tau = np.array([np.nanmean(iou[j, list(eval_classes)]) for j in range(3)])
    return iou, per_tau, float(np.mean(per_tau))
