"""The simtown sensor rig: nuScenes' six cameras and LIDAR_TOP with their real calibration.

SOURCE: the numbers below are copied from
``/work/shared/data/nuscenes-mini-1sample/v1.0-mini/calibrated_sensor.json`` (nuScenes v1.0-mini,
log n015-2018-07-24-11-22-45+0800, the calibration of scene-0061), whose camera intrinsics are for
the full 1600 x 900 image. Translations are ``ego_SE3_sensor`` in metres, rotations ``(w, x, y, z)``
quaternions; the ego frame is x forward, y left, z up with z = 0 on the ground.

The capture offsets of the cameras relative to the lidar keyframe come from the same sample's
``sample_data.json`` (camera timestamp minus lidar timestamp), so simtown cameras fire at the
same staggered instants as the real rig.

The lidar is modelled as a Velodyne HDL-32E (nuScenes LIDAR_TOP): 32 beams with elevations from
-30.67 to +10.67 degrees in equal steps; ring 0 is the lowest beam, as in nuScenes' ``.pcd.bin``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Final

import numpy as np

FULL_IMAGE_SIZE_PX: Final[tuple[int, int]] = (1600, 900)  # (width, height) of the calibration

CAMERA_CHANNELS: Final[tuple[str, ...]] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)
LIDAR_CHANNEL: Final[str] = "LIDAR_TOP"

# channel -> (translation_m, rotation_wxyz, (fx, fy, cx, cy) at 1600x900, capture offset in us)
_CALIBRATION: Final[
    dict[str, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], int]]
] = {
    "CAM_FRONT": (
        (1.70079118954, 0.0159456324149, 1.51095763913),
        (0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755),
        (1266.417203046554, 1266.417203046554, 816.2670197447984, 491.50706579294757),
        -35491,
    ),
    "CAM_FRONT_RIGHT": (
        (1.5508477543, -0.493404796419, 1.49574800619),
        (0.2060347966337182, -0.2026940577919598, 0.6824507824531167, -0.6713610884174485),
        (1260.8474446004698, 1260.8474446004698, 807.968244525554, 495.3344268742088),
        -27612,
    ),
    "CAM_FRONT_LEFT": (
        (1.52387798135, 0.494631336551, 1.50932822144),
        (0.6757265034669446, -0.6736266522251881, 0.21214015046209478, -0.21122827103904068),
        (1272.5979470598488, 1272.5979470598488, 826.6154927353808, 479.75165386361925),
        -43107,
    ),
    "CAM_BACK": (
        (0.0283260309358, 0.00345136761476, 1.57910346144),
        (0.5037872666382278, -0.49740249788611096, -0.4941850223835201, 0.5045496097725578),
        (809.2209905677063, 809.2209905677063, 829.2196003259838, 481.77842384512485),
        -10426,
    ),
    "CAM_BACK_LEFT": (
        (1.03569100218, 0.484795032713, 1.59097014818),
        (0.6924185592174665, -0.7031619420114925, -0.11648342771943819, 0.11203317912370753),
        (1256.7414812095406, 1256.7414812095406, 792.1125740759628, 492.7757465151356),
        -528,
    ),
    "CAM_BACK_RIGHT": (
        (1.0148780988, -0.480568219723, 1.56239545128),
        (0.12280980120078765, -0.132400842670559, -0.7004305821388234, 0.690496031265798),
        (1259.5137405846733, 1259.5137405846733, 807.2529053838625, 501.19579884916527),
        -20058,
    ),
    "LIDAR_TOP": (
        (0.943713, 0.0, 1.84023),
        (0.7077955119163518, -0.006492242056004365, 0.010646214713995808, -0.7063073142877817),
        (),
        0,
    ),
}

HDL32_ELEVATIONS_DEG: Final[np.ndarray] = np.linspace(-30.67, 10.67, 32)


def quaternion_wxyz_to_matrix(quat_wxyz: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """(3, 3) float64 rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def se3_matrix(rotation: np.ndarray, translation_m: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """(4, 4) float64 ``dst_SE3_src`` from a (3, 3) rotation and a (3,) translation in metres."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation_m
    return out


@dataclass(frozen=True)
class CameraCalibration:
    """One camera of the rig at the rendered image size.

    Attributes:
        channel: nuScenes channel name, e.g. ``CAM_FRONT``.
        translation_m: (3,) camera origin in the ego frame.
        rotation_wxyz: (4,) quaternion of ``ego_SE3_cam``'s rotation.
        intrinsics: (3, 3) float64 pinhole matrix for ``width_px`` x ``height_px``.
        width_px, height_px: rendered image size.
        time_offset_us: capture time minus the lidar keyframe time, microseconds.
    """

    channel: str
    translation_m: tuple[float, float, float]
    rotation_wxyz: tuple[float, float, float, float]
    intrinsics: np.ndarray
    width_px: int
    height_px: int
    time_offset_us: int

    def __post_init__(self) -> None:
        if self.intrinsics.shape != (3, 3):
            raise ValueError(
                f"{self.channel}: intrinsics must be (3, 3), got {self.intrinsics.shape}"
            )

    @cached_property
    def ego_SE3_cam(self) -> np.ndarray:  # noqa: N802 (frame-named transform)
        """(4, 4) camera (x right, y down, z forward) to ego."""
        return se3_matrix(quaternion_wxyz_to_matrix(self.rotation_wxyz), self.translation_m)


@dataclass(frozen=True)
class LidarCalibration:
    """The rotating lidar: ``ego_SE3_lidar``, beam elevations and the azimuth sampling.

    Attributes:
        translation_m, rotation_wxyz: ``ego_SE3_lidar`` as in nuScenes.
        elevations_rad: (n_rings,) beam elevations, ascending (ring 0 lowest).
        n_azimuth: azimuth steps per sweep.
        max_range_m: returns at or beyond this range are dropped.
    """

    translation_m: tuple[float, float, float]
    rotation_wxyz: tuple[float, float, float, float]
    elevations_rad: np.ndarray
    n_azimuth: int = 1024
    max_range_m: float = 90.0

    @cached_property
    def ego_SE3_lidar(self) -> np.ndarray:  # noqa: N802 (frame-named transform)
        """(4, 4) lidar (x right, y forward, z up in nuScenes) to ego."""
        return se3_matrix(quaternion_wxyz_to_matrix(self.rotation_wxyz), self.translation_m)

    @cached_property
    def azimuths_rad(self) -> np.ndarray:
        """(n_azimuth,) azimuth of each column in the lidar frame, from -pi, increasing."""
        return -np.pi + (np.arange(self.n_azimuth) + 0.5) * (2 * np.pi / self.n_azimuth)

    @cached_property
    def directions_lidar(self) -> np.ndarray:
        """(n_rings, n_azimuth, 3) unit ray directions in the lidar frame."""
        el = self.elevations_rad[:, None]
        az = self.azimuths_rad[None, :]
        return np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], -1
        )


@dataclass(frozen=True)
class Rig:
    """Six cameras and LIDAR_TOP; see :func:`make_rig`."""

    cameras: tuple[CameraCalibration, ...]
    lidar: LidarCalibration

    def camera(self, channel: str) -> CameraCalibration:
        for cam in self.cameras:
            if cam.channel == channel:
                return cam
        raise KeyError(f"rig has no camera {channel!r}; channels are {CAMERA_CHANNELS}")


def make_rig(
    width_px: int = 400, height_px: int = 225, n_azimuth: int = 1024, max_range_m: float = 90.0
) -> Rig:
    """The nuScenes rig with intrinsics scaled from 1600 x 900 to ``width_px`` x ``height_px``.

    Scaling follows the pixel-centre convention of :mod:`queryocc_pl.geometry.pinhole` (pixel
    edges scale, so ``c' = c * s``).
    """
    if width_px <= 0 or height_px <= 0:
        raise ValueError(f"image size must be positive, got {width_px}x{height_px}")
    sx = width_px / FULL_IMAGE_SIZE_PX[0]
    sy = height_px / FULL_IMAGE_SIZE_PX[1]
    cameras = []
    for channel in CAMERA_CHANNELS:
        translation, rotation, (fx, fy, cx, cy), offset_us = _CALIBRATION[channel]
        intrinsics = np.array([[fx * sx, 0.0, cx * sx], [0.0, fy * sy, cy * sy], [0.0, 0.0, 1.0]])
        cameras.append(
            CameraCalibration(
                channel=channel,
                translation_m=translation,  # type: ignore[arg-type]
                rotation_wxyz=rotation,  # type: ignore[arg-type]
                intrinsics=intrinsics,
                width_px=width_px,
                height_px=height_px,
                time_offset_us=offset_us,
            )
        )
    translation, rotation, _, _ = _CALIBRATION[LIDAR_CHANNEL]
    lidar = LidarCalibration(
        translation_m=translation,  # type: ignore[arg-type]
        rotation_wxyz=rotation,  # type: ignore[arg-type]
        elevations_rad=np.deg2rad(HDL32_ELEVATIONS_DEG),
        n_azimuth=n_azimuth,
        max_range_m=max_range_m,
    )
    return Rig(cameras=tuple(cameras), lidar=lidar)
