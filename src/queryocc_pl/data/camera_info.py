"""One camera image of a keyframe, as every dataset adapter hands it on: file, time, calibration,
and the ego pose at its capture.

The three adapters build it through their constructor (:meth:`CameraInfo.from_nuscenes`,
:meth:`CameraInfo.from_av2`, :meth:`CameraInfo.from_nuplan`), which validates what the dataset's
metadata gave and names the record in its error, so bad calibration fails at set-up rather than as
NaNs inside a training step. Poses are float64 ``(4, 4)``; ``world_SE3_ego`` is in the dataset's
world frame: nuScenes' and nuPlan's global frame, AV2's city frame (``city_SE3_ego``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from queryocc_pl.calibration import check_rotation_matrix, se3_from_translation_quaternion
from queryocc_pl.errors import QueryOccInputError


def nuscenes_record_name(table: str, record: dict[str, Any], tables: str | Path | None) -> str:
    """``<table> <token> in <tables>/<table>.json``: a nuScenes record and its file, for errors
    (without ``tables``, the file is left out)."""
    where = f" in {Path(tables) / f'{table}.json'}" if tables is not None else ""
    return f"{table} {record.get('token', '?')}{where}"


@dataclass(frozen=True)
class CameraInfo:
    """One camera image of a keyframe.

    Attributes:
        channel: the camera's name (``CAM_FRONT``, ``ring_front_center``, ``CAM_F0`` ...).
        filename: the image path relative to the dataset root; also the pseudo-label cache key.
        timestamp_us: capture time, microseconds.
        intrinsics: ``(3, 3)`` pinhole intrinsics of the stored image, px.
        width_px, height_px: the stored image's size (0 = not recorded).
        ego_SE3_cam: ``(4, 4)`` camera -> ego.
        world_SE3_ego: ``(4, 4)`` ego -> world at the capture time (global; AV2: city).
    """

    channel: str
    filename: str
    timestamp_us: int
    intrinsics: np.ndarray
    width_px: int
    height_px: int
    ego_SE3_cam: np.ndarray
    world_SE3_ego: np.ndarray

    def validated(self, what: str, intrinsics_field: str = "intrinsics") -> CameraInfo:
        """This camera after checking every field; errors name ``what`` (and the intrinsics by
        the dataset's own field name, ``intrinsics_field``).

        Raises:
            ValueError: an empty file name, a negative size, intrinsics that are not a finite
                ``(3, 3)`` with positive focal lengths, or a pose that is not a finite rigid
                ``(4, 4)`` (last row ``0 0 0 1``, an orthonormal rotation block:
                :func:`~queryocc_pl.geometry.se3.check_rotation_matrix`).
        """
        if not self.filename:
            raise QueryOccInputError(f"{what}: empty image file name")
        if self.width_px < 0 or self.height_px < 0:
            raise QueryOccInputError(f"{what}: invalid image size {self.width_px}x{self.height_px}")
        k = self.intrinsics
        if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise QueryOccInputError(f"{what}: invalid {intrinsics_field} {k.tolist()}")
        for name in ("ego_SE3_cam", "world_SE3_ego"):
            pose = getattr(self, name)
            if (
                pose.shape != (4, 4)
                or not np.isfinite(pose).all()
                or not np.array_equal(pose[3], [0.0, 0.0, 0.0, 1.0])
            ):
                raise QueryOccInputError(f"{what}: {name} is not a finite rigid (4, 4) transform")
            check_rotation_matrix(pose[:3, :3], f"{what}: {name}")
        return self

    @classmethod
    def from_nuscenes(
        cls,
        sample_data: dict[str, Any],
        calibrated_sensor: dict[str, Any],
        ego_pose: dict[str, Any],
        what: str,
        tables: str | Path | None = None,
    ) -> CameraInfo:
        """From the image's ``sample_data`` record and the ``calibrated_sensor`` and ``ego_pose``
        records it points to; errors name ``what``, the record and, given the folder of the
        tables (``<dataroot>/<version>``), its file."""
        calibration = nuscenes_record_name("calibrated_sensor", calibrated_sensor, tables)
        pose = nuscenes_record_name("ego_pose", ego_pose, tables)
        return cls(
            channel=sample_data["channel"],
            filename=sample_data["filename"],
            timestamp_us=int(sample_data["timestamp"]),
            intrinsics=np.asarray(calibrated_sensor["camera_intrinsic"], dtype=np.float64),
            width_px=int(sample_data["width"]),
            height_px=int(sample_data["height"]),
            ego_SE3_cam=se3_from_translation_quaternion(
                calibrated_sensor["translation"],
                calibrated_sensor["rotation"],
                f"{what} calibration ({calibration})",
            ),
            world_SE3_ego=se3_from_translation_quaternion(
                ego_pose["translation"], ego_pose["rotation"], f"{what} ego pose ({pose})"
            ),
        ).validated(what, intrinsics_field="camera_intrinsic")

    @classmethod
    def from_av2(
        cls,
        filename: str,
        calibration: tuple[np.ndarray, int, int],
        ego_SE3_cam: np.ndarray,
        city_SE3_ego: np.ndarray,
        what: str,
    ) -> CameraInfo:
        """From an AV2 image ``<split>/<log>/sensors/cameras/<camera>/<ns>.jpg`` (relative to the
        dataset root: the camera is its folder, the capture time in nanoseconds its stem), the
        camera's ``intrinsics.feather`` row as ``(K, width, height)``, its
        ``egovehicle_SE3_sensor.feather`` row and the city pose at the image time."""
        path = PurePosixPath(filename)
        if not path.stem.isdigit():
            raise QueryOccInputError(f"{what}: {filename} is not named by its nanosecond timestamp")
        intrinsics, width_px, height_px = calibration
        camera = cls(
            path.parent.name, filename, int(path.stem) // 1000, intrinsics, int(width_px),
            int(height_px), ego_SE3_cam, city_SE3_ego,
        )  # fmt: skip
        return camera.validated(what)

    @classmethod
    def from_nuplan(
        cls,
        channel: str,
        filename: str,
        timestamp_us: int,
        intrinsics: np.ndarray,
        size_px: tuple[int, int],
        ego_SE3_cam: np.ndarray,
        global_SE3_ego: np.ndarray,
        what: str,
    ) -> CameraInfo:
        """From a nuPlan ``image`` row, its ``camera`` row and the ``ego_pose`` of the image."""
        width_px, height_px = (int(v) for v in size_px)
        camera = cls(
            channel, filename, int(timestamp_us), intrinsics, width_px, height_px, ego_SE3_cam,
            global_SE3_ego,
        )  # fmt: skip
        return camera.validated(what)
