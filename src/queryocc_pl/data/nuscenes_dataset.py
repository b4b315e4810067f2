"""The nuScenes-format ``Dataset``: one keyframe -> one :class:`QueryOccSample`.

Reads real nuScenes (trainval, mini) and simtown alike, from a :class:`NuScenesIndex`: the six
camera images of the keyframe (resized/cropped, intrinsics updated), every camera pose expressed
in the ego frame at t0 (the keyframe's LIDAR_TOP timestamp), the window's pseudo-labels from the
cache and/or its lidar sweeps for supervision, and for evaluation the Occ3D GT and the RayIoU
origins of the scene.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.classes import UNKNOWN_TRAIN_ID
from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.image_transform import ResizeCrop, normalise
from queryocc_pl.data.keyframe_dataset import KeyframeDataset, SampleConfig, sensor_to_ego_t0
from queryocc_pl.data.nuscenes_index import KeyframeInfo
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.formats.lidarseg_labels import read_lidarseg_bin
from queryocc_pl.formats.occ3d import load_occ3d_labels, rayiou_origins_from_poses
from queryocc_pl.supervision.frame import FrameObservation
from queryocc_pl.supervision.lidar_points import lidar_cloud

log = logging.getLogger(__name__)


def read_nuscenes_sweep(path: Path) -> np.ndarray:
    """``(p, 3)`` float32 points of a ``.pcd.bin`` (5 float32 per point) in the sensor frame,
    every point in file order (non-finite ones included; nuScenes-lidarseg labels index them).

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: naming the file, when it is empty or truncated (its size is not a positive
            multiple of 20 bytes = 5 float32 x, y, z, intensity, ring).
    """
    if not path.is_file():
        raise InputFileMissingError(f"lidar file is missing: {path}")
    size_bytes = path.stat().st_size
    if size_bytes == 0 or size_bytes % (5 * 4):
        raise QueryOccInputError(
            f"{path}: lidar file is {size_bytes} bytes; expected a positive multiple of 20 "
            "(5 float32 per point: x, y, z, intensity, ring) — empty or truncated"
        )
    return np.fromfile(path, dtype=np.float32).reshape(-1, 5)[:, :3]


def read_lidarseg_sweep(
    sweep_path: Path, labels_path: Path, train_table: np.ndarray
) -> tuple[np.ndarray, Tensor]:
    """A LIDAR_TOP sweep in file order (:func:`read_nuscenes_sweep`) and its nuScenes-lidarseg
    labels as ``(p,)`` int64 trained ids through ``train_table`` (lidarseg index -> trained id),
    -1 where not evaluated (no trained class, or a non-finite point)."""
    raw = read_nuscenes_sweep(sweep_path)
    indices = read_lidarseg_bin(labels_path, len(raw)).astype(np.int64)
    labels = torch.from_numpy(train_table[indices].astype(np.int64))
    labels[~torch.from_numpy(np.isfinite(raw).all(axis=1))] = UNKNOWN_TRAIN_ID
    return raw, labels


def read_nuscenes_lidar(path: Path) -> np.ndarray:
    """The finite points of :func:`read_nuscenes_sweep` (same errors)."""
    points = read_nuscenes_sweep(path)
    return points[np.isfinite(points).all(axis=1)]


@dataclass(frozen=True)
class NuScenesSampleConfig(SampleConfig):
    """Per-sample options of the dataset (the datamodule builds it from its arguments).

    Attributes:
        with_eval_targets: add the Occ3D GT and the RayIoU origins (validation and test).
        occ3d_root: the Occ3D ``gts`` folder (default ``<dataroot>/gts``).
        with_lidarseg: add the lidar-segmentation keys (``lidarseg_*``, see
            :class:`~queryocc_pl.data.batch.QueryOccSample`); needs nuScenes-lidarseg.
        (the others: :class:`SampleConfig`)
    """

    with_eval_targets: bool = False
    occ3d_root: str | None = None
    with_lidarseg: bool = False


class NuScenesDataset(KeyframeDataset):
    """Keyframes of a :class:`NuScenesIndex` as unified samples.

    Arguments as :class:`KeyframeDataset` (``index`` a :class:`NuScenesIndex`, ``config`` a
    :class:`NuScenesSampleConfig`).
    """

    default_name = "nuscenes"
    root_field = "dataroot"
    complete_cache = True

    def _add_lidar(self, frame: FrameObservation, info: KeyframeInfo, t0_inv: np.ndarray) -> None:
        points = read_nuscenes_lidar(self.root / info.lidar_filename)
        points = points[np.linalg.norm(points[:, :2], axis=1) > self.config.min_lidar_range_m]
        ego_t0_SE3_lidar = sensor_to_ego_t0(t0_inv, info.global_SE3_ego, info.ego_SE3_lidar)
        pts = torch.from_numpy(points).float()
        frame.lidar_points = pts @ ego_t0_SE3_lidar[:3, :3].T + ego_t0_SE3_lidar[:3, 3]
        frame.lidar_origin = ego_t0_SE3_lidar[:3, 3].clone()

    def _input_camera(self, cam: CameraInfo) -> tuple[Tensor, Tensor]:
        """Normalised, resized/cropped image and its intrinsics."""
        recorded = f"the tables say {cam.width_px}x{cam.height_px}"
        h_out, w_out = self.config.image_hw
        if cam.height_px <= 0:  # size not in the tables: fit to the decoded image
            image = self._read_image(cam, recorded)
            transform = ResizeCrop.fit(image.shape[1], image.shape[0], w_out, h_out)
            intrinsics = transform.intrinsics(torch.from_numpy(cam.intrinsics).float())
            return normalise(transform.apply(image)), intrinsics
        transform = ResizeCrop.fit(cam.width_px, cam.height_px, w_out, h_out)
        return self._resized_input(cam, recorded, transform)

    def _reference_pose(self, info: KeyframeInfo) -> np.ndarray:
        return info.global_SE3_ego

    def _eval_fields(self, keyframe: int, current: FrameObservation) -> dict[str, Tensor]:
        fields = self._eval_targets(keyframe) if self.config.with_eval_targets else {}
        if self.config.with_lidarseg:
            fields.update(self._lidarseg_fields(keyframe, current))
        return fields

    def _lidarseg_fields(self, i: int, current: FrameObservation) -> dict[str, Tensor]:
        """The keyframe sweep's points in ego t0, their lidarseg labels as trained ids, and the
        pseudo-labels' ids for them (:func:`~queryocc_pl.supervision.lidar_points.lidar_cloud`: the
        lidar source's projection into the keyframe's semantic maps; -1 without semantics)."""
        info = self.index.keyframes[i]
        table = self.index.lidarseg_train_ids
        if table is None or info.lidarseg_filename is None:
            raise QueryOccInputError(
                f"sample {info.token}: no nuScenes-lidarseg labels for its LIDAR_TOP sweep "
                f"(expected a lidarseg.json record in {self.root / self.index.version}); "
                "lidarseg=true needs nuScenes-lidarseg in the dataroot"
            )
        raw, labels = read_lidarseg_sweep(
            self.root / info.lidar_filename, self.root / info.lidarseg_filename, table
        )
        finite = torch.from_numpy(np.isfinite(raw).all(axis=1))
        ego_SE3_lidar = torch.from_numpy(info.ego_SE3_lidar).float()
        points = torch.from_numpy(np.where(np.isfinite(raw), raw, 0.0)).float()
        points = points @ ego_SE3_lidar[:3, :3].T + ego_SE3_lidar[:3, 3]
        frame = replace(
            current,
            lidar_points=points,
            lidar_origin=ego_SE3_lidar[:3, 3].clone(),
            lidar_time_s=current.time_s,
        )
        config = replace(self.config.supervision, use_vfm=False)
        pseudo = lidar_cloud(frame, config).sem.long() if config.use_semantics else None
        if pseudo is None or pseudo.shape[0] != points.shape[0]:
            pseudo = torch.full_like(labels, UNKNOWN_TRAIN_ID)
        pseudo[~finite] = UNKNOWN_TRAIN_ID
        return {"lidarseg_points": points, "lidarseg_labels": torch.stack([labels, pseudo], dim=1)}

    def _eval_targets(self, i: int) -> dict[str, Tensor]:
        info = self.index.keyframes[i]
        occ3d_root = Path(self.config.occ3d_root) if self.config.occ3d_root else self.root / "gts"
        labels = load_occ3d_labels(occ3d_root / info.scene_name / info.token / "labels.npz")
        scene = [self.index.keyframes[j] for j in self.index.scene_keyframes(i)]
        origins = rayiou_origins_from_poses(
            info.index_in_scene,
            np.stack([k.global_SE3_ego for k in scene]),
            np.stack([k.ego_SE3_lidar for k in scene]),
        )
        return {
            "occ3d_semantics": torch.as_tensor(labels["semantics"], dtype=torch.uint8),
            "mask_camera": torch.as_tensor(labels["mask_camera"]).bool(),
            "ray_origins": torch.as_tensor(origins, dtype=torch.float64),
        }
