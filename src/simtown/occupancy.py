"""Occ3D-format ground truth of a simtown keyframe: voxel semantics and visibility masks.

``semantics[ix, iy, iz]`` (uint8, Occ3D ids, 17 = free) covers ``geometry.OCC3D_GRID`` in the
ego frame of the keyframe. A voxel takes the class of a solid if any of its 2 x 2 x 2 sub-voxel
sample points lies inside it (so 0.25 m poles and cones are not lost between voxel centres);
the ground is solid below z = 0, so every voxel whose lower face is below the ground plane is
ground, classed by the ground map at the voxel centre. Objects are written after the ground,
in primitive order.

Visibility follows Occ3D's ray-casting definition (a voxel is observed when a sensor ray
reaches it before or at the first occupied voxel on the ray) evaluated per voxel against the
ray-cast depth: a voxel counts as observed by a camera when its centre projects into the image
no further than half a voxel diagonal behind the farthest first hit of the 3 x 3 pixels around
it (or a ray there hits nothing);
for the lidar, when a beam passes within the voxel's angular radius and the voxel centre is
not beyond that beam's return (or maximum range) by more than half a diagonal. These two
functions are checked against a plain voxel-walking reference in the tests.
"""

from __future__ import annotations

import functools
from typing import Final

import cv2
import numpy as np

from queryocc_pl.classes import OCC3D_FREE_ID, TRAIN_TO_OCC3D
from queryocc_pl.geometry import OCC3D_GRID, VoxelGrid
from simtown.primitives import Primitives, bounding_corners, contains_local, to_local
from simtown.rig import CameraCalibration, LidarCalibration
from simtown.world import GroundMap

TRAIN_TO_OCC3D_ARRAY: Final[np.ndarray] = np.array(TRAIN_TO_OCC3D, np.uint8)
HALF_DIAGONAL_M: Final[float] = float(np.sqrt(3.0) / 2.0 * OCC3D_GRID.voxel_size_m)
SUBSAMPLE_OFFSETS: Final[np.ndarray] = np.array(
    [[sx, sy, sz] for sx in (-0.25, 0.25) for sy in (-0.25, 0.25) for sz in (-0.25, 0.25)]
)  # in voxel units from the centre


def grid_axes(grid: VoxelGrid = OCC3D_GRID) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel-centre coordinates (metres, ego frame) along x, y and z."""
    return tuple(  # type: ignore[return-value]
        lo + (np.arange(n) + 0.5) * grid.voxel_size_m
        for lo, n in zip(grid.lower_m, grid.shape, strict=False)
    )


@functools.lru_cache(maxsize=4)
def voxel_centres_ego(grid: VoxelGrid = OCC3D_GRID) -> np.ndarray:
    """(x * y * z, 3) float32 voxel centres in the ego frame, C order over (x, y, z); cached."""
    ax, ay, az = grid_axes(grid)
    out = np.stack(np.meshgrid(ax, ay, az, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    out.flags.writeable = False
    return out


def occupancy_semantics(
    prims: Primitives, ground: GroundMap, town_SE3_ego: np.ndarray, grid: VoxelGrid = OCC3D_GRID
) -> np.ndarray:
    """(x, y, z) uint8 Occ3D semantics of the posed world in the ego frame ``town_SE3_ego``."""
    size = grid.voxel_size_m
    ax, ay, az = grid_axes(grid)
    out = np.full(grid.shape, OCC3D_FREE_ID, np.uint8)
    # Ground: classed per column at the voxel centre (the ego's z = 0 is the town's ground).
    cx, cy = np.meshgrid(ax, ay, indexing="ij")
    col_town = (
        np.stack([cx, cy, np.zeros_like(cx)], -1) @ town_SE3_ego[:3, :3].T + town_SE3_ego[:3, 3]
    )
    ground_ids = TRAIN_TO_OCC3D_ARRAY[ground.train_id_at(col_town[..., 0], col_town[..., 1])]
    lower_z = az - size / 2
    ground_height_ego = -town_SE3_ego[2, 3]
    below = lower_z < ground_height_ego
    out[:, :, below] = ground_ids[:, :, None]
    # Solids: each primitive tests the sub-samples of the voxels in its ego-frame AABB.
    ego_SE3_town = np.linalg.inv(town_SE3_ego)
    corners = bounding_corners(prims) @ ego_SE3_town[:3, :3].T + ego_SE3_town[:3, 3]
    lo = np.floor((corners.min(1) - np.array(grid.lower_m)) / size).astype(np.int64)
    hi = np.floor((corners.max(1) - np.array(grid.lower_m)) / size).astype(np.int64) + 1
    lo = np.clip(lo, 0, grid.shape)
    hi = np.clip(hi, 0, grid.shape)
    inside_grid = np.flatnonzero((hi > lo).all(1))
    offsets = SUBSAMPLE_OFFSETS * size
    for p in inside_grid:
        (x0, y0, z0), (x1, y1, z1) = lo[p], hi[p]
        centres = np.stack(np.meshgrid(ax[x0:x1], ay[y0:y1], az[z0:z1], indexing="ij"), -1)
        samples = centres[..., None, :] + offsets  # (bx, by, bz, 8, 3)
        samples_town = samples @ town_SE3_ego[:3, :3].T + town_SE3_ego[:3, 3]
        local = to_local(samples_town, prims.centre_m[p], prims.yaw_rad[p])
        occupied = contains_local(int(prims.kind[p]), prims.half_m[p], local).any(-1)
        block = out[x0:x1, y0:y1, z0:z1]
        block[occupied] = TRAIN_TO_OCC3D_ARRAY[prims.train_id[p]]
    return out


def camera_visibility(
    depth_m: np.ndarray,
    calib: CameraCalibration,
    cam_SE3_ego: np.ndarray,
    grid: VoxelGrid = OCC3D_GRID,
    margin_m: float = HALF_DIAGONAL_M,
) -> np.ndarray:
    """(x, y, z) bool: voxels observed by one camera given its rendered z-depth (0 = no hit).

    Args:
        depth_m: (h, w) z-depth of the first hit along each pixel's ray, 0 for sky.
        calib: the camera (intrinsics at the size of ``depth_m``).
        cam_SE3_ego: (4, 4) keyframe ego frame to this camera (at its capture time).
    """
    centres = voxel_centres_ego(grid)
    cam = centres @ cam_SE3_ego[:3, :3].T.astype(np.float32) + cam_SE3_ego[:3, 3].astype(np.float32)
    z = cam[:, 2]
    front = z > 0.05
    k = calib.intrinsics
    zs = np.where(front, z, 1.0)
    u = k[0, 0] * cam[:, 0] / zs + k[0, 2]
    v = k[1, 1] * cam[:, 1] / zs + k[1, 2]
    # A voxel whose centre projects just outside the image still has rays through its edge:
    # accept centres within the voxel's projected radius of the border, clamped onto it.
    pad = k[0, 0] * margin_m / zs
    h, w = depth_m.shape
    in_view = front & (u > -pad) & (u < w + pad) & (v > -pad) & (v < h + pad)
    col = np.clip(np.floor(u[in_view]), 0, w - 1).astype(np.int64)
    row = np.clip(np.floor(v[in_view]), 0, h - 1).astype(np.int64)
    seen = np.zeros(len(centres), bool)
    # The farthest hit among the 3 x 3 neighbouring pixels: a voxel centre falls between pixel
    # rays, and at grazing angles on the ground one pixel row spans metres of depth.
    far = np.where(depth_m > 0, depth_m, np.float32(1e6)).astype(np.float32)
    far = cv2.dilate(far, np.ones((3, 3), np.uint8))
    seen[in_view] = z[in_view] <= far[row, col] + margin_m
    return seen.reshape(grid.shape)


def lidar_visibility(
    range_image_m: np.ndarray,
    calib: LidarCalibration,
    lidar_SE3_ego: np.ndarray,
    grid: VoxelGrid = OCC3D_GRID,
    margin_m: float = HALF_DIAGONAL_M,
) -> np.ndarray:
    """(x, y, z) bool: voxels traversed by a lidar beam before or at its return.

    Args:
        range_image_m: (n_rings, n_azimuth) range per beam, ``max_range_m`` for no return.
        lidar_SE3_ego: (4, 4) keyframe ego frame to the lidar.
    """
    centres = voxel_centres_ego(grid)
    pts = centres @ lidar_SE3_ego[:3, :3].T.astype(np.float32) + lidar_SE3_ego[:3, 3].astype(
        np.float32
    )
    rng = np.linalg.norm(pts, axis=-1)
    elevation = np.arcsin(np.clip(pts[:, 2] / np.maximum(rng, 1e-9), -1, 1))
    azimuth = np.arctan2(pts[:, 1], pts[:, 0])
    angular_radius = np.arcsin(np.clip(HALF_DIAGONAL_M / np.maximum(rng, 1e-9), 0, 1))
    el = calib.elevations_rad
    ring = np.clip(np.searchsorted(el, elevation), 1, len(el) - 1)
    ring = np.where(np.abs(el[ring - 1] - elevation) < np.abs(el[ring] - elevation), ring - 1, ring)
    step = 2 * np.pi / calib.n_azimuth
    col = np.floor((azimuth + np.pi) / step).astype(np.int64) % calib.n_azimuth
    near_beam = np.abs(el[ring] - elevation) <= angular_radius
    seen = near_beam & (rng <= range_image_m[ring, col] + margin_m)
    return seen.reshape(grid.shape)
