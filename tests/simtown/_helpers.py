"""Tiny hand-made worlds for the simtown tests."""

from __future__ import annotations

import numpy as np

from queryocc_pl.classes import TRAIN_CLASS_NAMES
from simtown.primitives import BOX, CYLINDER, Primitives
from simtown.rig import CameraCalibration
from simtown.world import GROUND_ROAD, GroundMap

TID = {name: i for i, name in enumerate(TRAIN_CLASS_NAMES)}


def make_ground(code: int = GROUND_ROAD, half_extent_m: float = 120.0) -> GroundMap:
    n = int(2 * half_extent_m / 0.5)
    return GroundMap((-half_extent_m, -half_extent_m), 0.5, np.full((n, n), code, np.uint8))


def make_prims(rows: list[tuple[int, tuple, tuple, float, str]]) -> Primitives:
    """Rows of (kind, centre, half, yaw, class name); one object per row."""
    n = len(rows)
    return Primitives(
        kind=np.array([r[0] for r in rows], np.int8),
        centre_m=np.array([r[1] for r in rows], float).reshape(n, 3),
        half_m=np.array([r[2] for r in rows], float).reshape(n, 3),
        yaw_rad=np.array([r[3] for r in rows], float),
        train_id=np.array([TID[r[4]] for r in rows], np.int16),
        object_id=np.arange(n, dtype=np.int32),
        albedo=np.full((n, 3), 0.5, np.float32),
        texture=np.zeros(n, np.int8),
    )


def make_wall_world(wall_x_m: float = 20.0) -> Primitives:
    """A 0.4 m thick, 60 m high, 40 m wide manmade wall facing the ego at x = ``wall_x_m``."""
    return make_prims([(BOX, (wall_x_m + 0.2, 0.0, 30.0), (0.2, 20.0, 30.0), 0.0, "manmade")])


def make_forward_camera(
    width_px: int = 64, height_px: int = 36, height_m: float = 1.5
) -> CameraCalibration:
    """A level camera at (0, 0, height_m) looking along ego +x (cam z = ego x, cam y = -ego z)."""
    f = width_px / 2.0
    intrinsics = np.array([[f, 0.0, width_px / 2.0], [0.0, f, height_px / 2.0], [0.0, 0.0, 1.0]])
    return CameraCalibration(
        channel="CAM_FRONT",
        translation_m=(0.0, 0.0, height_m),
        rotation_wxyz=(0.5, -0.5, 0.5, -0.5),
        intrinsics=intrinsics,
        width_px=width_px,
        height_px=height_px,
        time_offset_us=0,
    )


__all__ = [
    "BOX",
    "CYLINDER",
    "TID",
    "make_forward_camera",
    "make_ground",
    "make_prims",
    "make_wall_world",
]
