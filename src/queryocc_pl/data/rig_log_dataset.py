"""The rig-log ``Dataset``: one keyframe of a user's recording -> one :class:`QueryOccSample`.

Per sample: every camera's image nearest the keyframe, undistorted to a pinhole image when its
lens distorts (OpenCV maps computed once per camera and process,
:class:`~queryocc_pl.geometry.undistortion.CameraLens`), resized/cropped to the one network input
size with its intrinsics updated; every camera pose in the ego frame at t0 (the reference time)
taken at the image's own time; and for supervision the window's sweeps (lidar by default) plus
whatever the pseudo-label cache holds (cache key = the image path relative to the root).

Cameras of any size: each is scaled to cover the network input and cropped (as the nuScenes
loader: centred horizontally, the bottom kept), or, with ``horizon_fraction``, cropped around its
principal-point row as the AV2 loader does for its portrait camera
(:func:`~queryocc_pl.data.av2_dataset.horizon_resize_crop`).

Lidar: ``lidar/<timestamp_ns>.npy`` holds ``(N, 3+)`` points in the lidar frame (x, y, z, then
anything); returns nearer than ``min_lidar_range_m`` to the lidar horizontally (the ego's own
body) are dropped, as for nuScenes' roof lidar, and every ray starts at the lidar.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from jaxtyping import Float32
from torch import Tensor

from queryocc_pl.data.av2_dataset import horizon_resize_crop
from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.image_transform import ResizeCrop, normalise
from queryocc_pl.data.keyframe_dataset import KeyframeDataset, SampleConfig, sensor_to_ego_t0
from queryocc_pl.data.rig_log_files import RigLogFileError
from queryocc_pl.data.rig_log_index import RigKeyframe
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.supervision.frame import FrameObservation


def read_rig_sweep(path: Path) -> Float32[np.ndarray, "p 3"]:
    """The finite ``(p, 3)`` float32 points (lidar frame, metres) of a ``.npy`` sweep.

    Raises:
        InputFileMissingError: the file is missing.
        RigLogFileError: not a ``.npy`` array of shape ``(N, 3+)`` and a floating dtype.
    """
    if not path.is_file():
        raise InputFileMissingError(f"lidar sweep is missing: {path}")
    try:
        points = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise RigLogFileError(f"{path}: not a readable .npy array ({err})") from err
    if points.ndim != 2 or points.shape[1] < 3 or points.dtype.kind != "f":
        raise RigLogFileError(
            f"{path}: expected a float32 (N, 3+) array of x, y, z[, intensity] in the lidar "
            f"frame, got {points.dtype} {points.shape}"
        )
    xyz = points[:, :3].astype(np.float32)
    return xyz[np.isfinite(xyz).all(axis=1)]


@dataclass(frozen=True)
class RigLogSampleConfig(SampleConfig):
    """Per-sample options of :class:`RigLogDataset` (the datamodule builds it).

    Attributes:
        horizon_fraction: None = cover-scale and keep the bottom (nuScenes); a fraction = put
            the principal-point row there (:func:`horizon_resize_crop`).
        (the others: :class:`SampleConfig`)
    """

    horizon_fraction: float | None = None


class RigLogDataset(KeyframeDataset):
    """Keyframes of a :class:`~queryocc_pl.data.rig_log_index.RigLogIndex` as unified samples.

    Arguments as :class:`KeyframeDataset` (``index`` a ``RigLogIndex``, ``config`` a
    :class:`RigLogSampleConfig`).
    """

    default_name = "rig"

    def _frame_time(self, info: RigKeyframe, t0: RigKeyframe) -> tuple[float, int]:
        return (info.timestamp_ns - t0.timestamp_ns) * 1e-9, t0.timestamp_ns // 1000

    def _reference_pose(self, info: RigKeyframe) -> np.ndarray:
        return info.world_SE3_ego

    def _frame(self, info: RigKeyframe, t0: RigKeyframe, t0_inv: np.ndarray) -> FrameObservation:
        frame = super()._frame(info, t0, t0_inv)
        if self.config.supervision.uses_lidar:  # the sweep's own time, not the reference's
            frame.lidar_time_s = (info.lidar_timestamp_ns - t0.timestamp_ns) * 1e-9
        return frame

    def _add_lidar(self, frame: FrameObservation, info: RigKeyframe, t0_inv: np.ndarray) -> None:
        if info.lidar_filename is None or info.lidar_world_SE3_ego is None:
            raise QueryOccInputError(
                f"rig log {info.log_id}: keyframe {info.token} has no lidar sweep"
            )
        points = read_rig_sweep(self.root / info.lidar_filename)
        points = points[np.linalg.norm(points[:, :2], axis=1) > self.config.min_lidar_range_m]
        ego_SE3_lidar = self.index.ego_SE3_lidar[info.log_id]
        ego_t0_SE3_lidar = sensor_to_ego_t0(t0_inv, info.lidar_world_SE3_ego, ego_SE3_lidar)
        rotation, translation = ego_t0_SE3_lidar[:3, :3], ego_t0_SE3_lidar[:3, 3]
        frame.lidar_points = torch.from_numpy(points) @ rotation.T + translation
        frame.lidar_origin = translation.clone()

    def _transform(self, cam: CameraInfo) -> ResizeCrop:
        h_out, w_out = self.config.image_hw
        if self.config.horizon_fraction is None:
            return ResizeCrop.fit(cam.width_px, cam.height_px, w_out, h_out)
        cy_px = float(cam.intrinsics[1, 2])
        fraction = self.config.horizon_fraction
        return horizon_resize_crop(cam.width_px, cam.height_px, cy_px, w_out, h_out, fraction)

    def _input_camera(self, cam: CameraInfo) -> tuple[Tensor, Tensor]:
        """Normalised, undistorted, resized/cropped image and its intrinsics."""
        recorded = f"rig.yaml says {cam.width_px}x{cam.height_px} for camera {cam.channel!r}"
        transform = self._transform(cam)
        lens = self.index.lens(cam)
        if not lens.is_distorted:
            return self._resized_input(cam, recorded, transform)
        # undistorted at the stored size (the maps are made for it), then resized
        image = lens.undistort(self._read_image(cam, recorded))
        intrinsics = transform.intrinsics(torch.from_numpy(cam.intrinsics).float())
        return normalise(transform.apply(image)), intrinsics
