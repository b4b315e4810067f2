"""Lidar rendering: the sensor's ray image, spherical culling rectangles, and the sweep.

Lidar rays are unit vectors (the ray parameter ``t`` is the range); the culling rectangle of a
primitive is its azimuth/elevation bounds (see :mod:`simtown.raycast`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simtown.primitives import Primitives, bounding_corners
from simtown.raycast import GROUND_INDEX, cast
from simtown.rig import LidarCalibration
from simtown.shading import surface_albedo, surface_normals
from simtown.world import GROUND_CODE_TO_TRAIN, GroundMap


@dataclass(frozen=True)
class LidarSweep:
    """A rendered lidar sweep (returns only).

    Attributes:
        points: (n, 5) float32 x, y, z (lidar frame, metres), intensity (0..255), ring index.
        train_id: (n,) uint8 class of each return.
        object_id: (n,) int32 world object of each return, -1 for the ground.
        range_image_m: (n_rings, n_azimuth) float32 range, ``max_range_m`` where no return.
    """

    points: np.ndarray
    train_id: np.ndarray
    object_id: np.ndarray
    range_image_m: np.ndarray


def lidar_rays(
    town_SE3_lidar: np.ndarray, calib: LidarCalibration
) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) and (n_rings, n_azimuth, 3) float32 unit town-frame directions."""
    dirs = calib.directions_lidar @ town_SE3_lidar[:3, :3].T
    return town_SE3_lidar[:3, 3].copy(), dirs.astype(np.float32)


def spherical_rects(
    prims: Primitives, lidar_SE3_town: np.ndarray, calib: LidarCalibration
) -> tuple[list[tuple[int, int, int, int, int]], np.ndarray]:
    """Conservative ``(prim, row0, row1, col0, col1)`` lidar rectangles, split at the seam.

    Also returns (n,) a lower bound of each primitive's range (its horizontal distance).

    Azimuth bounds come from the box corners (exact for a convex solid that does not surround
    the lidar's vertical axis, else all columns); elevation bounds from the height range and
    the nearest/farthest horizontal distance, padded by 2 degrees for the sensor's tilt.
    """
    corners = bounding_corners(prims) @ lidar_SE3_town[:3, :3].T + lidar_SE3_town[:3, 3]
    centre = prims.centre_m @ lidar_SE3_town[:3, :3].T + lidar_SE3_town[:3, 3]
    az_c = np.arctan2(centre[:, 1], centre[:, 0])
    az = np.arctan2(corners[..., 1], corners[..., 0])
    rel = np.angle(np.exp(1j * (az - az_c[:, None])))
    az_lo, az_hi = az_c + rel.min(1), az_c + rel.max(1)
    horiz = np.linalg.norm(corners[..., :2], axis=-1)
    r_max = horiz.max(1)
    r_min = np.maximum(horiz.min(1) - 2 * np.linalg.norm(prims.half_m[:, :2], axis=1), 0.0)
    surrounds = r_min <= 0.0
    z_lo, z_hi = corners[..., 2].min(1), corners[..., 2].max(1)
    with np.errstate(divide="ignore"):
        el_hi = np.arctan2(z_hi, np.where(z_hi > 0, np.maximum(r_min, 1e-6), r_max))
        el_lo = np.arctan2(z_lo, np.where(z_lo > 0, r_max, np.maximum(r_min, 1e-6)))
    pad = np.deg2rad(2.0)
    rows_lo = np.searchsorted(calib.elevations_rad, el_lo - pad, side="left")
    rows_hi = np.searchsorted(calib.elevations_rad, el_hi + pad, side="right")
    n_az = calib.n_azimuth
    step = 2 * np.pi / n_az
    col_lo = np.floor((az_lo + np.pi) / step - 0.5).astype(np.int64) - 1
    col_hi = np.ceil((az_hi + np.pi) / step - 0.5).astype(np.int64) + 2
    near_enough = (r_min - 1.0) < calib.max_range_m
    out: list[tuple[int, int, int, int, int]] = []
    for i in np.flatnonzero((rows_hi > rows_lo) & near_enough):
        r0, r1 = int(rows_lo[i]), int(rows_hi[i])
        if surrounds[i] or col_hi[i] - col_lo[i] >= n_az:
            out.append((int(i), r0, r1, 0, n_az))
            continue
        c0, c1 = int(col_lo[i]), int(col_hi[i])
        if c0 < 0:
            out.append((int(i), r0, r1, c0 + n_az, n_az))
            c0 = 0
        if c1 > n_az:
            out.append((int(i), r0, r1, 0, c1 - n_az))
            c1 = n_az
        out.append((int(i), r0, r1, c0, c1))
    return out, r_min


def render_lidar(
    prims: Primitives,
    n_objects: int,
    ground: GroundMap,
    town_SE3_lidar: np.ndarray,
    calib: LidarCalibration,
) -> LidarSweep:
    """Cast one lidar sweep; returns at or beyond ``max_range_m`` are dropped."""
    origin, dirs = lidar_rays(town_SE3_lidar, calib)
    lidar_SE3_town = np.linalg.inv(town_SE3_lidar)
    rects, near_range = spherical_rects(prims, lidar_SE3_town, calib)
    result = cast(prims, n_objects, origin, dirs, rects, near_range, ground, calib.max_range_m)
    hit = result.prim_index != -1
    # Column-major order (all rings of one azimuth, then the next), as nuScenes stores sweeps.
    hit_t = hit.T
    t = result.t.T[hit_t]
    index = result.prim_index.T[hit_t]
    ring = np.broadcast_to(np.arange(hit.shape[0])[None, :], hit_t.shape)[hit_t]
    dirs_lidar = np.broadcast_to(calib.directions_lidar.transpose(1, 0, 2), (*hit_t.shape, 3))[
        hit_t
    ]
    xyz = dirs_lidar * t[:, None]
    dirs_town = dirs.transpose(1, 0, 2)[hit_t]
    points_town = origin + dirs_town * t[:, None]
    albedo = surface_albedo(prims, ground, index, points_town)
    normal = surface_normals(prims, index, points_town)
    incidence = np.abs((normal * dirs_town).sum(-1))
    intensity = np.clip(np.round(albedo.mean(-1) * incidence * 120.0), 0, 255)
    ground_hit = index == GROUND_INDEX
    train = np.empty(len(index), np.uint8)
    train[ground_hit] = GROUND_CODE_TO_TRAIN[
        ground.code_at(points_town[ground_hit, 0], points_town[ground_hit, 1])
    ]
    train[~ground_hit] = prims.train_id[index[~ground_hit]]
    object_id = np.full(len(index), -1, np.int32)
    object_id[~ground_hit] = prims.object_id[index[~ground_hit]]
    points = np.concatenate([xyz, intensity[:, None], ring[:, None]], 1).astype(np.float32)
    range_image = np.where(hit, result.t, calib.max_range_m).astype(np.float32)
    return LidarSweep(points, train, object_id, range_image)
