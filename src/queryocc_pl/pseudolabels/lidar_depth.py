"""Sparse depth maps from projected lidar (``queryocc-prep depth --provider lidar``).

For each keyframe camera image: the keyframe's LIDAR_TOP sweep, optionally with ``K`` sweeps
before and after it along the ``sample_data`` chain, is moved into the camera with
ego-motion compensation: each sweep uses its *own* ego pose (at the sweep's timestamp) to reach
the global frame, and the image uses the ego pose at the *image's* timestamp to leave it,

    cam_SE3_lidar = inv(global_SE3_ego(t_image) @ ego_SE3_cam) @ global_SE3_ego(t_sweep) @ ego_SE3_lidar,

which is exact for the static world (moving objects smear over the extra sweeps, which is why
``K = 0`` is the default). Each pixel keeps the z-depth of the nearest point that falls into it
(pixel ``(col, row) = floor(u, v)``, the centre of the top-left pixel being ``(0.5, 0.5)``), at full
resolution or resized by ``--scale`` (intrinsics scaled per axis). Most pixels stay 0 (= none).

Composed in float64: global coordinates are kilometres, and float32 would cost centimetres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from jaxtyping import Float, Int
from pyquaternion import Quaternion

from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.geometry.se3 import unit_quaternion_wxyz
from queryocc_pl.pseudolabels.images import ImageRecord, PrepError, scaled_intrinsics, scaled_size

LIDAR_DEPTH_VERSION: Final[str] = "1"
#: Points nearer than this to the camera plane are dropped (behind or on the image plane).
MIN_CAMERA_DEPTH_M: Final[float] = 0.1
#: Returns within this horizontal range of the lidar hit the ego vehicle's own body.
DEFAULT_MIN_LIDAR_RANGE_M: Final[float] = 1.0


def read_lidar_file(path: Path) -> Float[np.ndarray, "p 5"]:
    """Raw ``(p, 5)`` float32 rows (x, y, z, intensity, ring) of a nuScenes ``.pcd.bin``.

    Not ``data.nuscenes_dataset.read_nuscenes_lidar``: that drops non-finite points (which would
    misalign lidarseg's per-point labels) and importing the dataset module costs seconds.
    """
    if not path.is_file():
        raise PrepError(f"lidar file is missing: {path}")
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % 5:
        raise PrepError(f"{path}: {raw.size * 4} bytes is not a multiple of 5 float32 per point")
    return raw.reshape(-1, 5)


def pose_matrix(
    translation: Sequence[float], rotation_wxyz: Sequence[float], what: str = "nuScenes pose"
) -> np.ndarray:
    """``(4, 4)`` float64 SE3 from a nuScenes translation and ``(w, x, y, z)`` quaternion; a
    quaternion that is not unit raises ``ValueError`` naming ``what``
    (:func:`~queryocc_pl.geometry.se3.unit_quaternion_wxyz`)."""
    out = np.eye(4)
    out[:3, :3] = Quaternion(unit_quaternion_wxyz(rotation_wxyz, what)).rotation_matrix
    out[:3, 3] = np.asarray(translation, dtype=np.float64)
    return out


def transform_points(
    dst_SE3_src: Float[np.ndarray, "4 4"], points_src: Float[np.ndarray, "p 3"]
) -> Float[np.ndarray, "p 3"]:
    """Apply a ``(4, 4)`` transform to ``(p, 3)`` points (float64 result)."""
    points = np.asarray(points_src, dtype=np.float64)
    return points @ dst_SE3_src[:3, :3].T + dst_SE3_src[:3, 3]


def project_to_pixels(
    points_cam: Float[np.ndarray, "p 3"],
    intrinsics: Float[np.ndarray, "3 3"],
    image_hw: tuple[int, int],
    min_depth_m: float = MIN_CAMERA_DEPTH_M,
) -> tuple[
    Int[np.ndarray, " sel"],
    Int[np.ndarray, " sel"],
    Float[np.ndarray, " sel"],
    Int[np.ndarray, " sel"],
]:
    """Pixels hit by camera-frame points: ``(rows, cols, depth_m, point_index)`` of the visible ones.

    A point is visible when its z-depth exceeds ``min_depth_m`` and ``floor(u, v)`` is inside
    the ``(h, w)`` image.
    """
    points = np.asarray(points_cam, dtype=np.float64)
    z_m = points[:, 2]
    front = np.isfinite(points).all(axis=1) & (z_m > min_depth_m)
    uvw = points[front] @ np.asarray(intrinsics, dtype=np.float64).T
    u = uvw[:, 0] / uvw[:, 2]
    v = uvw[:, 1] / uvw[:, 2]
    cols = np.floor(u)
    rows = np.floor(v)
    h, w = image_hw
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    index = np.flatnonzero(front)[inside]
    return rows[inside].astype(np.int64), cols[inside].astype(np.int64), z_m[index], index


def nearest_per_pixel(
    rows: Int[np.ndarray, " sel"],
    cols: Int[np.ndarray, " sel"],
    depth_m: Float[np.ndarray, " sel"],
    width_px: int,
) -> Int[np.ndarray, " hit"]:
    """Positions (into the inputs) of the nearest point of each hit pixel, one per pixel.

    Sorted by pixel then depth (a stable sort: equal depths keep the lower input position), the
    first entry of every pixel run wins; the result is in raster order of the pixels.
    """
    linear = rows * width_px + cols
    order = np.lexsort((depth_m, linear))
    first = np.ones(order.size, dtype=bool)
    first[1:] = linear[order][1:] != linear[order][:-1]
    return order[first]


def sparse_depth_map(
    points_cam: Float[np.ndarray, "p 3"],
    intrinsics: Float[np.ndarray, "3 3"],
    image_hw: tuple[int, int],
    min_depth_m: float = MIN_CAMERA_DEPTH_M,
) -> Float[np.ndarray, "h w"]:
    """``(h, w)`` float32 z-depth of the nearest projected point per pixel, 0 where none."""
    rows, cols, z_m, _ = project_to_pixels(points_cam, intrinsics, image_hw, min_depth_m)
    keep = nearest_per_pixel(rows, cols, z_m, image_hw[1])
    depth = np.zeros(image_hw, dtype=np.float32)
    depth[rows[keep], cols[keep]] = z_m[keep]
    return depth


@dataclass(frozen=True)
class LidarSweep:
    """One LIDAR_TOP sweep: its file (relative to the dataroot) and pose at its timestamp."""

    filename: str
    timestamp_us: int
    global_SE3_lidar: np.ndarray  # (4, 4) float64 = global_SE3_ego(t_sweep) @ ego_SE3_lidar


def _sweep(nusc: Any, sd_token: str) -> LidarSweep:
    sd = nusc.get("sample_data", sd_token)
    calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    tables = f" in {Path(nusc.dataroot) / nusc.version}" if hasattr(nusc, "dataroot") else ""
    what = f"sample_data {sd_token}"
    global_SE3_ego = pose_matrix(
        pose["translation"], pose["rotation"], f"{what} ego_pose {sd['ego_pose_token']}{tables}"
    )
    ego_SE3_lidar = pose_matrix(
        calib["translation"],
        calib["rotation"],
        f"{what} calibrated_sensor {sd['calibrated_sensor_token']}{tables}",
    )
    return LidarSweep(sd["filename"], int(sd["timestamp"]), global_SE3_ego @ ego_SE3_lidar)


def collect_sweeps(nusc: Any, lidar_token: str, num_sweeps: int) -> list[LidarSweep]:
    """The keyframe sweep, then up to ``num_sweeps`` before it, then up to ``num_sweeps`` after.

    Follows the ``sample_data`` ``prev``/``next`` chain (which includes non-keyframe sweeps);
    fewer are returned at the ends of a scene.
    """
    if num_sweeps < 0:
        raise ValueError(f"collect_sweeps: num_sweeps must be >= 0, got {num_sweeps}")
    sweeps = [_sweep(nusc, lidar_token)]
    for direction in ("prev", "next"):
        token = nusc.get("sample_data", lidar_token)[direction]
        for _ in range(num_sweeps):
            if not token:
                break
            sweeps.append(_sweep(nusc, token))
            token = nusc.get("sample_data", token)[direction]
    return sweeps


class LidarDepthProvider:
    """Sparse lidar depth for keyframe camera images.

    Args:
        nusc: the loaded devkit (for the sweep chain).
        dataroot: where ``samples/`` and ``sweeps/`` are.
        num_sweeps: ``K``, sweeps taken on each side of the keyframe sweep.
        scale: stored resolution relative to the image, in (0, 1].
        min_range_m: drop returns nearer than this (horizontal, lidar frame): the ego body.
    """

    def __init__(
        self,
        nusc: Any,
        dataroot: str | Path,
        num_sweeps: int = 0,
        scale: float = 1.0,
        min_range_m: float = DEFAULT_MIN_LIDAR_RANGE_M,
    ) -> None:
        self.nusc = nusc
        self.dataroot = Path(dataroot)
        self.num_sweeps = num_sweeps
        self.scale = scale
        self.min_range_m = min_range_m
        self._points_key: str | None = None
        self._points_global: np.ndarray | None = None

    @property
    def parameters(self) -> dict[str, Any]:
        return {"sweeps": self.num_sweeps, "scale": self.scale, "min_range_m": self.min_range_m}

    def points_global(self, lidar_token: str) -> Float[np.ndarray, "p 3"]:
        """All sweeps' points in the global frame (cached for the six cameras of a keyframe)."""
        if self._points_key != lidar_token:
            clouds = []
            for sweep in collect_sweeps(self.nusc, lidar_token, self.num_sweeps):
                points = read_lidar_file(self.dataroot / sweep.filename)[:, :3]
                keep = np.isfinite(points).all(axis=1)
                keep &= np.linalg.norm(points[:, :2], axis=1) > self.min_range_m
                points = points[keep]
                clouds.append(transform_points(sweep.global_SE3_lidar, points))
            self._points_global = np.concatenate(clouds, axis=0)
            self._points_key = lidar_token
        assert self._points_global is not None
        return self._points_global

    def __call__(self, record: ImageRecord) -> Float[np.ndarray, "h w"]:
        """``(h, w)`` float32 sparse z-depth (metres, 0 = none) at the stored resolution."""
        if record.lidar_token is None:
            raise PrepError(f"{record.rel}: not a nuScenes image (no LIDAR_TOP token)")
        return camera_depth_map(record.camera, self.points_global(record.lidar_token), self.scale)


def camera_depth_map(
    cam: CameraInfo, points_global: Float[np.ndarray, "p 3"], scale: float
) -> Float[np.ndarray, "h w"]:
    """``(h, w)`` float32 sparse z-depth of world-frame points in camera ``cam`` (the ego pose at
    the image's own time), at ``scale`` times the image resolution."""
    image_hw = (cam.height_px, cam.width_px)
    out_hw = scaled_size(cam.height_px, cam.width_px, scale)
    cam_SE3_global = np.linalg.inv(cam.world_SE3_ego @ cam.ego_SE3_cam)
    points_cam = transform_points(cam_SE3_global, points_global)
    return sparse_depth_map(points_cam, scaled_intrinsics(cam.intrinsics, image_hw, out_hw), out_hw)
