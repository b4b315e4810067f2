"""Ray-cast rendering of a posed simtown world: camera RGB/depth/semantics and lidar sweeps.

Fast path (see :func:`cast`): every primitive's bounding box is mapped to a conservative
rectangle of the sensor's ray image (pinhole projection of the near-plane-clipped box for a
camera, azimuth/elevation bounds for the lidar), and only the rays inside that rectangle are
tested against it, z-buffer style. :func:`simtown.primitives.intersect_all` is the
uncullled reference it is tested against. The ground plane z = 0 is intersected analytically
and classed by the world's ground map.

Camera rays are scaled so that their camera-frame z component is 1: the ray parameter ``t`` is
then the z-depth (what pseudo-depth caches store). Lidar rays are unit vectors (``t`` = range).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from simtown.primitives import (
    BOX_EDGES,
    TEX_FACADE,
    TEX_FOLIAGE,
    TEX_GLASS,
    TEX_STRIPES,
    Primitives,
    bounding_corners,
    normals_at,
    ray_distance,
)
from simtown.rig import CameraCalibration, LidarCalibration
from simtown.world import GROUND_ALBEDO, GROUND_CODE_TO_TRAIN, GROUND_MARKING, GroundMap

SUN_DIRECTION: Final[np.ndarray] = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])
AMBIENT: Final[float] = 0.35
CAMERA_MAX_DEPTH_M: Final[float] = 250.0
NEAR_M: Final[float] = 0.05
GROUND_INDEX: Final[int] = -2  # prim index of a ground hit; -1 = no hit (sky)
UNKNOWN_ID: Final[int] = 255
SKY_TOP: Final[np.ndarray] = np.array([0.35, 0.55, 0.9], np.float32)
SKY_HORIZON: Final[np.ndarray] = np.array([0.8, 0.87, 0.95], np.float32)


@dataclass(frozen=True)
class CastResult:
    """First hits of a ray image of shape (h, w).

    Attributes:
        t: (h, w) float32 ray parameter of the hit (z-depth for cameras, range for lidar),
            inf where nothing is hit.
        prim_index: (h, w) int64 index into the primitives, ``GROUND_INDEX`` for the ground,
            -1 for no hit.
        silhouette_px: (n_objects,) int64 rays hitting each object when nothing else occludes
            it (for nuScenes visibility levels).
    """

    t: np.ndarray
    prim_index: np.ndarray
    silhouette_px: np.ndarray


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


# ---------------------------------------------------------------------- ray images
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


def lidar_rays(
    town_SE3_lidar: np.ndarray, calib: LidarCalibration
) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) and (n_rings, n_azimuth, 3) float32 unit town-frame directions."""
    dirs = calib.directions_lidar @ town_SE3_lidar[:3, :3].T
    return town_SE3_lidar[:3, 3].copy(), dirs.astype(np.float32)


# ---------------------------------------------------------------------- culling rectangles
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


# ---------------------------------------------------------------------- casting
def cast(
    prims: Primitives,
    n_objects: int,
    origin_town: np.ndarray,
    dirs_town: np.ndarray,
    rects: list[tuple[int, int, int, int, int]],
    near_t: np.ndarray,
    ground: GroundMap | None,
    max_t: float,
    count_objects: np.ndarray | None = None,
) -> CastResult:
    """Nearest hit per ray over the primitives listed in ``rects`` (and the ground plane).

    Args:
        prims: the posed primitives.
        n_objects: number of world objects (length of the silhouette counter).
        origin_town: (3,) shared ray origin.
        dirs_town: (h, w, 3) float32 ray directions.
        rects: ``(prim, row0, row1, col0, col1)`` candidate rectangles.
        near_t: (n_prims,) lower bound of each primitive's hit parameter ``t``.
        ground: the ground map, or None for no ground plane.
        max_t: hits at or beyond this are dropped.
        count_objects: (n_objects,) bool, objects whose unoccluded silhouette is counted
            (None: none). Their primitives are never skipped by the occlusion test.

    The rectangles are visited object by object, nearest object first. The ground goes in
    first, so a primitive whose rectangle is already covered by hits nearer than ``near_t``
    cannot change anything and is skipped (occlusion culling), unless it is counted.
    """
    h, w = dirs_town.shape[:2]
    t_buf = np.full((h, w), np.inf, np.float32)
    index = np.full((h, w), -1, np.int64)
    if ground is not None:
        dz = dirs_town[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(dz < -1e-9, -origin_town[2] / dz, np.inf).astype(np.float32)
        on_ground = t_ground < max_t
        t_buf[on_ground] = t_ground[on_ground]
        index[on_ground] = GROUND_INDEX
    last_object = np.full((h, w), -1, np.int64)
    silhouette = np.zeros(n_objects, np.int64)
    counted = np.zeros(n_objects, bool) if count_objects is None else count_objects
    if rects:
        prim_of_rect = np.array([r[0] for r in rects])
        obj_of_rect = prims.object_id[prim_of_rect]
        object_near = np.full(n_objects, np.inf)
        np.minimum.at(object_near, obj_of_rect, near_t[prim_of_rect])
        order = np.lexsort((prim_of_rect, obj_of_rect, object_near[obj_of_rect]))
    else:
        order = np.zeros(0, np.int64)
    for k in order:
        p, r0, r1, c0, c1 = rects[k]
        oid = int(prims.object_id[p])
        t_view = t_buf[r0:r1, c0:c1]
        if not counted[oid] and t_view.max() < near_t[p]:
            continue
        block = dirs_town[r0:r1, c0:c1]
        t = ray_distance(prims, p, origin_town, block.reshape(-1, 3)).reshape(block.shape[:2])
        hit = t < max_t
        if not hit.any():
            continue
        if counted[oid]:
            seen = last_object[r0:r1, c0:c1]
            silhouette[oid] += int((hit & (seen != oid)).sum())
            seen[hit] = oid
        closer = t < t_view
        t_view[closer] = t[closer]
        index[r0:r1, c0:c1][closer] = p
    t_buf[t_buf >= max_t] = np.inf
    index[~np.isfinite(t_buf)] = -1
    return CastResult(t_buf, index, silhouette)


def _hash01(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, salt: int = 0) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer lattice cell."""
    h = (
        (ix.astype(np.int64) * 73856093)
        ^ (iy.astype(np.int64) * 19349663)
        ^ (iz.astype(np.int64) * 83492791)
    )
    h = (h ^ salt) & 0xFFFFFFFF
    h = ((h >> 16) ^ h) * 0x45D9F3B & 0xFFFFFFFF
    h = ((h >> 16) ^ h) * 0x45D9F3B & 0xFFFFFFFF
    h = (h >> 16) ^ h
    return (h & 0xFFFF).astype(np.float32) / 65536.0


def _noise(points: np.ndarray, cell_m: float, salt: int = 0) -> np.ndarray:
    cells = np.floor(points / cell_m).astype(np.int64)
    return _hash01(cells[:, 0], cells[:, 1], cells[:, 2], salt)


def surface_albedo(
    prims: Primitives, ground: GroundMap, index: np.ndarray, points_town: np.ndarray
) -> np.ndarray:
    """(r, 3) textured albedo at hit points (``index`` >= 0 or ``GROUND_INDEX``)."""
    albedo = np.zeros((len(index), 3), np.float32)
    is_ground = index == GROUND_INDEX
    if is_ground.any():
        pts = points_town[is_ground]
        code = ground.code_at(pts[:, 0], pts[:, 1])
        base = GROUND_ALBEDO[code]
        grain = 0.85 + 0.3 * _noise(pts, 0.35, 1)[:, None]
        tiles = np.ones(len(pts), np.float32)
        sidewalk = code == 2
        frac = np.abs(np.stack([pts[:, 0] % 0.6, pts[:, 1] % 0.6], -1))
        tiles[sidewalk & (frac.min(-1) < 0.05)] = 0.7
        ground_albedo = base * grain * tiles[:, None]
        ground_albedo[code == GROUND_MARKING] = GROUND_ALBEDO[GROUND_MARKING]
        albedo[is_ground] = ground_albedo
    obj = index >= 0
    if obj.any():
        p = index[obj]
        local = points_town[obj] - prims.centre_m[p]
        base = prims.albedo[p].copy()
        tex = prims.texture[p]
        factor = 0.9 + 0.2 * _noise(local, 0.25, 2)
        foliage = tex == TEX_FOLIAGE
        factor[foliage] = 0.55 + 0.9 * _noise(local[foliage], 0.18, 3)
        stripes = tex == TEX_STRIPES
        band = (np.floor((local[stripes, 2] + 10.0) / 0.25) % 2) == 0
        stripe_rgb = np.where(band[:, None], base[stripes], np.array([0.85, 0.1, 0.1], np.float32))
        base[stripes] = stripe_rgb
        facade = tex == TEX_FACADE
        if facade.any():
            lp = local[facade]
            along = lp[:, 0] + lp[:, 1]
            window = (
                ((along % 3.0) > 1.0)
                & ((along % 3.0) < 2.4)
                & ((lp[:, 2] + 50.0) % 3.2 > 1.2)
                & ((lp[:, 2] + 50.0) % 3.2 < 2.6)
            )
            fb = base[facade]
            fb[window] = np.array([0.2, 0.25, 0.35], np.float32)
            base[facade] = fb
        glass = tex == TEX_GLASS
        if glass.any():
            # Dark window bands on the upper half of vehicle bodies and cabins.
            lp = local[glass]
            band = (lp[:, 2] > 0.0) & (((lp[:, 2] + 50.0) % 1.4) > 0.7)
            gb = base[glass]
            gb[band] = gb[band] * 0.3
            base[glass] = gb
        albedo[obj] = base * factor[:, None]
    return albedo


def _normals(prims: Primitives, index: np.ndarray, points_town: np.ndarray) -> np.ndarray:
    normal = np.zeros_like(points_town)
    normal[:, 2] = 1.0
    obj = index >= 0
    if obj.any():
        normal[obj] = normals_at(prims, index[obj], points_town[obj])
    return normal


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
        normal = _normals(prims, hit_idx, points)
        shade = AMBIENT + (1 - AMBIENT) * np.clip(normal @ SUN_DIRECTION, 0.0, 1.0)
        colour[hit] = albedo * shade[:, None].astype(np.float32)
        rgb = np.clip(colour * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return CameraImage(rgb, depth, train, object_id, result.silhouette_px)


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
    normal = _normals(prims, index, points_town)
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
