"""The Argoverse 2 Sensor ``Dataset``: one keyframe (lidar sweep) -> one :class:`QueryOccSample`.

Per sample: the 7 ring-camera images nearest the sweep (resized/cropped to the one network input
size, intrinsics updated), every camera pose in the ego frame at t0 (the sweep time) taken at the
camera's own timestamp, and for supervision the window's sweeps (lidar by default) plus whatever
the pseudo-label cache holds (cache key = the image path relative to the dataset root).

Lidar: an AV2 sweep already merges the two roof VLP-32C in the ego frame at the sweep time.
Each point's ray origin is the lidar that measured it, told apart by ``laser_number`` (0-31 the
upper ``up_lidar``, 32-63 the lower ``down_lidar``), so free-space rays start where they really do.

Portrait and landscape cameras: ``ring_front_center`` is 1550x2048 (portrait), the others
2048x1550, and the network wants one size (e.g. 224x704, aspect 3.1). Every camera is scaled to
cover the output (as :meth:`ResizeCrop.fit`) and cropped to it; padding would leave the portrait
camera at a tenth of its resolution. The vertical crop window is placed by the camera's principal
point rather than at the bottom as for nuScenes: with AV2's 4:3 and 3:4 images a bottom crop would
show only the road just ahead of the car and miss the horizon, so the principal-point row (the
horizon of a level camera) is put at ``horizon_fraction`` of the output height (default 0.3:
about 16 deg below and 6 deg above the horizon for the landscape cameras at 224x704), clamped to
the image. The portrait camera loses its top and bottom (sky and bonnet) and keeps its full width.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.data.av2_index import LASERS_PER_LIDAR, AV2Keyframe
from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.image_transform import ResizeCrop
from queryocc_pl.data.keyframe_dataset import KeyframeDataset, SampleConfig, sensor_to_ego_t0
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.frame import FrameObservation

log = logging.getLogger(__name__)

#: The default supervision of datasets without pseudo-labels (frozen, so sharing it is safe).
LIDAR_SUPERVISION: Final[SupervisionConfig] = SupervisionConfig(source="lidar")


def horizon_resize_crop(
    width_in: int,
    height_in: int,
    cy_px: float,
    width_out: int,
    height_out: int,
    horizon_fraction: float = 0.3,
) -> ResizeCrop:
    """Cover-scale an image to ``width_out x height_out``, cropping around the principal point row.

    Args:
        width_in, height_in: stored image size, px.
        cy_px: principal point row of the stored image, px.
        width_out, height_out: network input size, px.
        horizon_fraction: where the principal-point row lands, as a fraction of ``height_out``
            from the top (clamped so the crop stays inside the image).

    Returns:
        The :class:`ResizeCrop`; horizontally centred like :meth:`ResizeCrop.fit`.
    """
    if not 0.0 <= horizon_fraction <= 1.0:
        raise ValueError(f"horizon_fraction must be in [0, 1], got {horizon_fraction}")
    cover = ResizeCrop.fit(width_in, height_in, width_out, height_out)
    resized_h = round(height_in * cover.scale)
    top = round(cy_px * cover.scale - horizon_fraction * height_out)
    top = min(max(top, 0), resized_h - height_out)
    return dataclasses.replace(cover, crop_top_px=top)


def read_av2_sweep(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Points and lidar id of an AV2 sweep feather.

    Returns:
        ``(p, 3)`` float32 points in the ego frame at the sweep time (metres) and ``(p,)`` int64
        lidar id (0 ``up_lidar``, 1 ``down_lidar``); non-finite points are dropped.

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: a column is missing or a laser number is outside 0..63.
    """
    from av2.utils.io import read_feather

    if not path.is_file():
        raise InputFileMissingError(f"AV2 lidar sweep is missing: {path}")
    table = read_feather(path)
    missing = [c for c in ("x", "y", "z", "laser_number") if c not in table.columns]
    if missing:
        raise QueryOccInputError(
            f"{path}: AV2 sweep lacks column(s) {missing}; has {list(table.columns)}"
        )
    points = table.loc[:, ["x", "y", "z"]].to_numpy(dtype=np.float32)
    laser = table["laser_number"].to_numpy().astype(np.int64)
    if laser.size and (laser.min() < 0 or laser.max() >= 2 * LASERS_PER_LIDAR):
        raise QueryOccInputError(f"{path}: laser_number outside 0..{2 * LASERS_PER_LIDAR - 1}")
    keep = np.isfinite(points).all(axis=1)
    return points[keep], laser[keep] // LASERS_PER_LIDAR


@dataclass(frozen=True)
class AV2SampleConfig(SampleConfig):
    """Per-sample options of :class:`AV2Dataset` (the datamodule builds it from its arguments).

    Attributes:
        supervision: how queries are made; ``lidar`` is the natural source for AV2.
        horizon_fraction: see :func:`horizon_resize_crop`.
        (the others: :class:`SampleConfig`)
    """

    supervision: SupervisionConfig = LIDAR_SUPERVISION
    horizon_fraction: float = 0.3


class AV2Dataset(KeyframeDataset):
    """Keyframes of an :class:`AV2Index` as unified samples.

    Arguments as :class:`KeyframeDataset` (``index`` an :class:`AV2Index`, ``config`` an
    :class:`AV2SampleConfig`).
    """

    default_name = "av2"

    def _frame_time(self, info: AV2Keyframe, t0: AV2Keyframe) -> tuple[float, int]:
        return (
            info.lidar_timestamp_ns - t0.lidar_timestamp_ns
        ) * 1e-9, t0.lidar_timestamp_ns // 1000

    def _add_lidar(self, frame: FrameObservation, info: AV2Keyframe, t0_inv: np.ndarray) -> None:
        points, lidar_id = read_av2_sweep(self.root / info.lidar_filename)
        ego_SE3_lidars = self.index.ego_SE3_lidars[info.log_id]  # (2, 4, 4) up, down
        origins = ego_SE3_lidars[lidar_id, :3, 3]
        keep = np.linalg.norm(points - origins, axis=1) > self.config.min_lidar_range_m
        ego_t0_SE3_ego = sensor_to_ego_t0(t0_inv, info.city_SE3_ego, np.eye(4))
        rotation, translation = ego_t0_SE3_ego[:3, :3], ego_t0_SE3_ego[:3, 3]
        frame.lidar_points = torch.from_numpy(points[keep]) @ rotation.T + translation
        frame.lidar_origin = torch.from_numpy(origins[keep]).float() @ rotation.T + translation

    def _input_camera(self, cam: CameraInfo) -> tuple[Tensor, Tensor]:
        """Normalised, resized/cropped image and its intrinsics."""
        recorded = f"intrinsics.feather says {cam.width_px}x{cam.height_px} for {cam.channel}"
        h_out, w_out = self.config.image_hw
        transform = horizon_resize_crop(
            cam.width_px,
            cam.height_px,
            float(cam.intrinsics[1, 2]),
            w_out,
            h_out,
            self.config.horizon_fraction,
        )
        return self._resized_input(cam, recorded, transform)

    def _reference_pose(self, info: AV2Keyframe) -> np.ndarray:
        return info.city_SE3_ego
