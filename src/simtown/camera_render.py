"""Camera rendering: pinhole ray images, culling rectangles, and the RGB / depth / class image.

Camera rays are scaled so that their camera-frame z component is 1: the ray parameter ``t`` is
then the z-depth (what pseudo-depth caches store). The culling rectangle of a primitive is the
pinhole projection of its near-plane-clipped bounding box (see :mod:`simtown.raycast`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from simtown.primitives import BOX_EDGES, Primitives, bounding_corners
from simtown.raycast import GROUND_INDEX, UNKNOWN_ID, cast
from simtown.rig import CameraCalibration
from simtown.shading import AMBIENT, SUN_DIRECTION, surface_albedo, surface_normals
from simtown.world import GROUND_CODE_TO_TRAIN, GroundMap

CAMERA_MAX_DEPTH_M: Final[float] = 250.0
NEAR_M: Final[float] = 0.05
SKY_TOP: Final[np.ndarray] = np.array([0.35, 0.55, 0.9], np.float32)
SKY_HORIZON: Final[np.ndarray] = np.array([0.8, 0.87, 0.95], np.float32)


@dataclass(frozen=True)
class CameraImage:
    """A rendered camera frame.

    Attributes:
        rgb: (h, w, 3) uint8.
        depth_m: (h, w) float32 z-depth, 0 where the ray hits nothing (sky).
        train_id: (h, w) uint8 trained class id, 255 for sky.
        object_id: (h, w) int32 world object, -1 for ground or sky.
        silhouette_px: (n_objects,) unoccluded pixel count of every object.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    train_id: np.ndarray
    object_id: np.ndarray
    silhouette_px: np.ndarray


def camera_rays(
    town_SE3_cam: np.ndarray, calib: CameraCalibration
) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) and (h, w, 3) float32 town-frame directions with camera-z component 1."""
    k_inv = np.linalg.inv(calib.intrinsics)
    u = np.arange(calib.width_px) + 0.5
    v = np.arange(calib.height_px) + 0.5
    uu, vv = np.meshgrid(u, v)
    pix = np.stack([uu, vv, np.ones_like(uu)], -1)
    dirs_cam = pix @ k_inv.T
    dirs = dirs_cam @ town_SE3_cam[:3, :3].T
    return town_SE3_cam[:3, 3].copy(), dirs.astype(np.float32)


def pinhole_rects(
    prims: Primitives, cam_SE3_town: np.ndarray, calib: CameraCalibration, max_depth_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 4) int ``(row0, row1, col0, col1)`` pixel rectangles (empty when row0 >= row1).

    Also returns (n,) the smallest z-depth of each clipped box (a lower bound of any hit's t).

    The bounding box is clipped at the near plane (its corners in front plus the points where
    its 12 edges cross the plane), projected, and grown by one pixel: the image of a convex
    solid is the hull of its projected vertices, so the rectangle is conservative.
    """
    corners = bounding_corners(prims) @ cam_SE3_town[:3, :3].T + cam_SE3_town[:3, 3]
    z = corners[..., 2]
    a, b = corners[:, BOX_EDGES[:, 0]], corners[:, BOX_EDGES[:, 1]]
    za, zb = z[:, BOX_EDGES[:, 0]], z[:, BOX_EDGES[:, 1]]
    crossing = (za - NEAR_M) * (zb - NEAR_M) < 0
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (NEAR_M - za) / (zb - za)
    cut = a + np.where(crossing, s, 0.0)[..., None] * (b - a)
    points = np.concatenate([corners, cut], 1)
    valid = np.concatenate([z >= NEAR_M, crossing], 1)
    pz = np.where(valid, np.maximum(points[..., 2], NEAR_M), 1.0)
    k = calib.intrinsics
    u = k[0, 0] * points[..., 0] / pz + k[0, 2]
    v = k[1, 1] * points[..., 1] / pz + k[1, 2]
    big = 1e9
    u_lo = np.where(valid, u, big).min(1)
    u_hi = np.where(valid, u, -big).max(1)
    v_lo = np.where(valid, v, big).min(1)
    v_hi = np.where(valid, v, -big).max(1)
    near_z = np.where(valid, points[..., 2], big).min(1)
    near_enough = near_z < max_depth_m
    rects = np.stack(
        [
            np.ceil(v_lo - 0.5) - 1,
            np.floor(v_hi - 0.5) + 2,
            np.ceil(u_lo - 0.5) - 1,
            np.floor(u_hi - 0.5) + 2,
        ],
        1,
    )
    rects = np.clip(np.nan_to_num(rects), -1, big).astype(np.int64)
    rects[:, 0:2] = np.clip(rects[:, 0:2], 0, calib.height_px)
    rects[:, 2:4] = np.clip(rects[:, 2:4], 0, calib.width_px)
    rects[~(valid.any(1) & near_enough)] = 0
    return rects, near_z


def render_camera(
    prims: Primitives,
    n_objects: int,
    ground: GroundMap,
    town_SE3_cam: np.ndarray,
    calib: CameraCalibration,
    with_rgb: bool = True,
    count_objects: np.ndarray | None = None,
) -> CameraImage:
    """Render one camera: colour, z-depth, trained class and object id per pixel.

    ``count_objects`` (n_objects,) bool selects the objects whose unoccluded silhouette is
    counted (see :func:`cast`).
    """
    origin, dirs = camera_rays(town_SE3_cam, calib)
    cam_SE3_town = np.linalg.inv(town_SE3_cam)
    rect_array, near_z = pinhole_rects(prims, cam_SE3_town, calib, CAMERA_MAX_DEPTH_M)
    keep = np.flatnonzero(
        (rect_array[:, 1] > rect_array[:, 0]) & (rect_array[:, 3] > rect_array[:, 2])
    )
    rects = [(int(i), *map(int, rect_array[i])) for i in keep]
    result = cast(
        prims, n_objects, origin, dirs, rects, near_z, ground, CAMERA_MAX_DEPTH_M, count_objects
    )
    h, w = result.t.shape
    index = result.prim_index
    hit = index != -1
    depth = np.where(hit, result.t, 0.0).astype(np.float32)
    train = np.full((h, w), UNKNOWN_ID, np.uint8)
    object_id = np.full((h, w), -1, np.int32)
    hit_idx = index[hit]
    points = origin + dirs[hit] * result.t[hit][:, None]
    classes = np.empty(len(hit_idx), np.uint8)
    ground_hit = hit_idx == GROUND_INDEX
    classes[ground_hit] = GROUND_CODE_TO_TRAIN[
        ground.code_at(points[ground_hit, 0], points[ground_hit, 1])
    ]
    classes[~ground_hit] = prims.train_id[hit_idx[~ground_hit]]
    train[hit] = classes
    oid = np.full(len(hit_idx), -1, np.int32)
    oid[~ground_hit] = prims.object_id[hit_idx[~ground_hit]]
    object_id[hit] = oid
    rgb = np.zeros((h, w, 3), np.uint8)
    if with_rgb:
        unit = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
        sky_mix = np.clip(unit[..., 2:3] * 3.0, 0.0, 1.0)
        colour = SKY_HORIZON * (1 - sky_mix) + SKY_TOP * sky_mix
        albedo = surface_albedo(prims, ground, hit_idx, points)
        normal = surface_normals(prims, hit_idx, points)
        shade = AMBIENT + (1 - AMBIENT) * np.clip(normal @ SUN_DIRECTION, 0.0, 1.0)
        colour[hit] = albedo * shade[:, None].astype(np.float32)
        rgb = np.clip(colour * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return CameraImage(rgb, depth, train, object_id, result.silhouette_px)
