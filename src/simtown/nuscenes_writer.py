"""nuScenes v1.0 records and files for simtown: tokens, table rows, and atomic file writers.

The records follow the nuScenes schema as nuscenes-devkit 1.2.0 reads it (see
``/work/shared/data/nuscenes-mini-1sample`` for a real example): ``ego_pose`` has one row per
``sample_data`` with the same token, ``calibrated_sensor`` holds ``ego_SE3_sensor`` as a
translation and a (w, x, y, z) quaternion, ``sample_annotation`` boxes are global with
``size = (width, length, height)``. Global coordinates are the town frame shifted so that the
town's lower corner is the global origin, which is where nuScenes' map masks put their origin
(10 px/m, row 0 at the top).
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np

from queryocc_pl.atomic_io import atomic_write_bytes
from simtown.lidarseg import lidarseg_category_table
from simtown.nuscenes_static import (
    ATTRIBUTE_TABLE,
    CATEGORY_TABLE,
    SENSOR_TABLE,
    VISIBILITY_TABLE,
)
from simtown.rig import LIDAR_CHANNEL, Rig
from simtown.world import GROUND_MARKING, GROUND_ROAD, GroundMap

TABLE_NAMES: Final[tuple[str, ...]] = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
    "lidarseg",
)
SCENE_TABLES: Final[tuple[str, ...]] = (
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "lidarseg",
)
JPEG_QUALITY: Final[int] = 92
CATEGORY_TOKEN: Final[dict[str, str]] = {r["name"]: r["token"] for r in CATEGORY_TABLE}
ATTRIBUTE_TOKEN: Final[dict[str, str]] = {r["name"]: r["token"] for r in ATTRIBUTE_TABLE}
SENSOR_TOKEN: Final[dict[str, str]] = {r["channel"]: r["token"] for r in SENSOR_TABLE}
VISIBILITY_BINS: Final[tuple[tuple[float, str], ...]] = ((0.4, "1"), (0.6, "2"), (0.8, "3"))


def make_token(seed: int, *parts: object) -> str:
    """Deterministic 32-hex-digit token of ``(seed, *parts)``."""
    key = "|".join(["simtown", str(seed), *map(str, parts)])
    return hashlib.md5(key.encode()).hexdigest()


def matrix_to_quaternion_wxyz(rotation: np.ndarray) -> list[float]:
    """(w, x, y, z) of a (3, 3) rotation matrix, w >= 0."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q_arr = np.asarray(q, float)
    q_arr = q_arr if q_arr[0] >= 0 else -q_arr
    return [float(v) for v in q_arr / np.linalg.norm(q_arr)]


def yaw_quaternion_wxyz(yaw_rad: float) -> list[float]:
    """(w, x, y, z) of a rotation by ``yaw_rad`` about z."""
    return [float(np.cos(yaw_rad / 2)), 0.0, 0.0, float(np.sin(yaw_rad / 2))]


def pose_record(token: str, timestamp_us: int, global_SE3_ego: np.ndarray) -> dict[str, Any]:
    """An ``ego_pose`` row."""
    return {
        "token": token,
        "timestamp": int(timestamp_us),
        "rotation": matrix_to_quaternion_wxyz(global_SE3_ego[:3, :3]),
        "translation": [float(v) for v in global_SE3_ego[:3, 3]],
    }


def calibrated_sensor_table(rig: Rig, seed: int) -> list[dict[str, Any]]:
    """One ``calibrated_sensor`` row per channel (shared by all scenes of the dataset)."""
    rows = []
    lidar = rig.lidar
    rows.append(
        {
            "token": make_token(seed, "calibrated_sensor", LIDAR_CHANNEL),
            "sensor_token": SENSOR_TOKEN[LIDAR_CHANNEL],
            "translation": list(lidar.translation_m),
            "rotation": list(lidar.rotation_wxyz),
            "camera_intrinsic": [],
        }
    )
    for cam in rig.cameras:
        rows.append(
            {
                "token": make_token(seed, "calibrated_sensor", cam.channel),
                "sensor_token": SENSOR_TOKEN[cam.channel],
                "translation": list(cam.translation_m),
                "rotation": list(cam.rotation_wxyz),
                "camera_intrinsic": [[float(v) for v in row] for row in cam.intrinsics],
            }
        )
    return rows


def static_tables(rig: Rig, seed: int) -> dict[str, list[dict[str, Any]]]:
    """The tables that do not depend on the scenes."""
    return {
        "attribute": [dict(r) for r in ATTRIBUTE_TABLE],
        # the lidarseg category table (with ``index``), which the devkit needs for lidarseg.json
        "category": lidarseg_category_table(
            CATEGORY_TABLE, lambda *parts: make_token(seed, *parts)
        ),
        "visibility": [dict(r) for r in VISIBILITY_TABLE],
        "sensor": [dict(r) for r in SENSOR_TABLE],
        "calibrated_sensor": calibrated_sensor_table(rig, seed),
    }


def visibility_token(fraction: float) -> str:
    """nuScenes visibility level token of a visible fraction (0..1)."""
    for upper, token in VISIBILITY_BINS:
        if fraction < upper:
            return token
    return "4"


def attribute_names(category: str, moving: bool) -> list[str]:
    """nuScenes attributes of an annotated object (one per object, none for movable objects)."""
    if category in ("vehicle.bicycle", "vehicle.motorcycle"):
        return ["cycle.with_rider" if moving else "cycle.without_rider"]
    if category.startswith("vehicle."):
        return ["vehicle.moving" if moving else "vehicle.parked"]
    if category.startswith("human.pedestrian"):
        return ["pedestrian.moving" if moving else "pedestrian.standing"]
    return []


def link_chain(records: list[dict[str, Any]]) -> None:
    """Set ``prev``/``next`` tokens of records already sorted in time."""
    for i, rec in enumerate(records):
        rec["prev"] = records[i - 1]["token"] if i > 0 else ""
        rec["next"] = records[i + 1]["token"] if i + 1 < len(records) else ""


# ---------------------------------------------------------------------- file writers
def dumps_json(obj: Any) -> bytes:
    """Canonical JSON bytes (stable key order, so equal tables are byte-identical)."""
    return json.dumps(obj, indent=1, sort_keys=True).encode()


def write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, dumps_json(obj))


def write_jpeg(path: Path, rgb: np.ndarray) -> None:
    """Write an (h, w, 3) uint8 RGB image as JPEG."""
    ok, data = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
    )
    if not ok:
        raise RuntimeError(f"{path}: JPEG encoding failed")
    atomic_write_bytes(path, data.tobytes())


def write_pcd_bin(path: Path, points: np.ndarray) -> None:
    """Write (n, 5) points as nuScenes' float32 ``.pcd.bin`` (x, y, z, intensity, ring)."""
    if points.ndim != 2 or points.shape[1] != 5:
        raise ValueError(f"{path}: expected (n, 5) lidar points, got {points.shape}")
    atomic_write_bytes(path, np.ascontiguousarray(points, np.float32).tobytes())


def write_occ3d_labels(
    path: Path, semantics: np.ndarray, mask_lidar: np.ndarray, mask_camera: np.ndarray
) -> None:
    """Write an Occ3D ``labels.npz``: three uint8 (200, 200, 16) arrays, compressed as Occ3D's."""
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        semantics=semantics.astype(np.uint8),
        mask_lidar=mask_lidar.astype(np.uint8),
        mask_camera=mask_camera.astype(np.uint8),
    )
    atomic_write_bytes(path, buffer.getvalue())


def write_map_png(path: Path, ground: GroundMap) -> None:
    """Write the drivable-area mask (255 = road) as a nuScenes map PNG, row 0 = largest y."""
    drivable = np.isin(ground.codes, (GROUND_ROAD, GROUND_MARKING)).astype(np.uint8) * 255
    ok, data = cv2.imencode(".png", np.ascontiguousarray(drivable.T[::-1]))
    if not ok:
        raise RuntimeError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, data.tobytes())
