"""Semantic maps from nuScenes-lidarseg (``queryocc-prep semantics --provider lidarseg``).

nuScenes-lidarseg gives one uint8 label per point of each *keyframe* LIDAR_TOP sweep
(``lidarseg/<version>/<sd_token>_lidarseg.bin``, indexed by ``category.json``'s ``index``, read
by the devkit into ``lidarseg_idx2name_mapping``). Points are projected into the keyframe cameras
exactly like :mod:`~queryocc_pl.pseudolabels.lidar_depth` (ego-motion compensated, nearest point
per pixel wins) and the label goes through the data tables

    lidarseg index -> category name -> ``classes.LIDARSEG_TO_OCC3D`` -> ``classes.OCC3D_TO_TRAIN``,

with ``others``/``other_flat`` (and any name missing from the table) -> 255 = unknown. Pixels no
point reaches are 255 too. Only keyframes carry lidarseg labels, so no extra sweeps are used.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import numpy as np
from jaxtyping import UInt8

from queryocc_pl.formats.lidarseg_labels import lidarseg_train_table, read_lidarseg_bin
from queryocc_pl.formats.pseudolabel_cache import UNKNOWN_SEMANTIC
from queryocc_pl.pseudolabels.images import ImageRecord, PrepError, scaled_intrinsics, scaled_size
from queryocc_pl.pseudolabels.lidar_depth import (
    DEFAULT_MIN_LIDAR_RANGE_M,
    nearest_per_pixel,
    project_to_pixels,
    read_lidar_file,
    transform_points,
)

LIDARSEG_VERSION: Final[str] = "1"


def lidarseg_lookup(idx2name: dict[int, str]) -> UInt8[np.ndarray, " 256"]:
    """``(256,)`` uint8 table: lidarseg index -> trained id (255 = unknown)."""
    table = lidarseg_train_table(idx2name)
    return np.where(table >= 0, table, UNKNOWN_SEMANTIC).astype(np.uint8)


def read_lidarseg_labels(path: Path, num_points: int) -> UInt8[np.ndarray, " p"]:
    """``(p,)`` uint8 labels of one sweep; the count must match the sweep's points."""
    try:
        return read_lidarseg_bin(path, num_points)
    except (OSError, ValueError) as error:
        raise PrepError(str(error)) from error


class LidarsegSemanticsProvider:
    """Per-pixel trained ids from lidarseg labels of the keyframe sweep.

    Args:
        nusc: the loaded devkit; must have lidarseg loaded (``nusc.lidarseg``).
        dataroot: dataset root.
        scale: stored resolution relative to the image, in (0, 1].
        min_range_m: drop returns of the ego body (horizontal range in the lidar frame).

    Raises:
        PrepError: the devkit found no lidarseg table.
    """

    def __init__(
        self,
        nusc: Any,
        dataroot: str | Path,
        scale: float = 1.0,
        min_range_m: float = DEFAULT_MIN_LIDAR_RANGE_M,
    ) -> None:
        if not getattr(nusc, "lidarseg", None):
            raise PrepError(
                f"no nuScenes-lidarseg in {dataroot} ({nusc.version}): expected "
                f"{Path(dataroot) / nusc.version / 'lidarseg.json'} and lidarseg/{nusc.version}/*.bin "
                "(download nuScenes-lidarseg from nuscenes.org and extract it into the dataroot)"
            )
        self.nusc = nusc
        self.dataroot = Path(dataroot)
        self.scale = scale
        self.min_range_m = min_range_m
        self.table = lidarseg_lookup(nusc.lidarseg_idx2name_mapping)
        self._files = {rec["sample_data_token"]: rec["filename"] for rec in nusc.lidarseg}

    @property
    def parameters(self) -> dict[str, Any]:
        return {"scale": self.scale, "min_range_m": self.min_range_m}

    def labelled_points(self, record: ImageRecord) -> tuple[np.ndarray, np.ndarray]:
        """``(p, 3)`` keyframe points in the global frame and their ``(p,)`` trained ids."""
        key = record.keyframe
        if record.lidar_token not in self._files:
            raise PrepError(
                f"sample {key.token}: no lidarseg record for LIDAR_TOP {record.lidar_token}"
            )
        raw = read_lidar_file(self.dataroot / key.lidar_filename)
        labels = read_lidarseg_labels(self.dataroot / self._files[record.lidar_token], len(raw))
        points = raw[:, :3]
        keep = np.isfinite(points).all(axis=1) & (
            np.linalg.norm(points[:, :2], axis=1) > self.min_range_m
        )
        global_SE3_lidar = key.global_SE3_ego @ key.ego_SE3_lidar
        return transform_points(global_SE3_lidar, points[keep]), self.table[labels[keep]]

    def __call__(self, record: ImageRecord) -> UInt8[np.ndarray, "h w"]:
        """``(h, w)`` uint8 trained ids (255 = unknown) at the stored resolution."""
        cam = record.camera
        image_hw = (cam.height_px, cam.width_px)
        out_hw = scaled_size(cam.height_px, cam.width_px, self.scale)
        points_global, train_ids = self.labelled_points(record)
        cam_SE3_global = np.linalg.inv(cam.world_SE3_ego @ cam.ego_SE3_cam)
        points_cam = transform_points(cam_SE3_global, points_global)
        intrinsics = scaled_intrinsics(cam.intrinsics, image_hw, out_hw)
        rows, cols, z_m, index = project_to_pixels(points_cam, intrinsics, out_hw)
        keep = nearest_per_pixel(rows, cols, z_m, out_hw[1])
        labels = np.full(out_hw, UNKNOWN_SEMANTIC, dtype=np.uint8)
        labels[rows[keep], cols[keep]] = train_ids[index[keep]]
        return labels
