"""The nuPlan ``Dataset``: one keyframe (``lidar_pc``) -> one :class:`QueryOccSample`.

Per sample: the 8 camera images nearest the keyframe (1920x1080, resized/cropped like nuScenes:
scale to cover, keep the bottom; their 16:9 aspect puts the horizon inside a 224x704 crop as for
nuScenes), each camera pose in ego t0 (the lidar time) from the image's own ego pose, and for
supervision the window's merged point clouds (lidar by default) plus whatever the pseudo-label
cache holds (cache key = ``filename_jpg``, the image path relative to ``sensor_blobs``).

Lidar: ``MergedPointCloud/*.pcd`` merges nuPlan's five lidars in the frame of the ``lidar`` row
(``ego_SE3_lidar``). Its ``lidar_info`` field names the source lidar but the database holds no
per-lidar extrinsics, so every ray starts at the merged lidar's origin (the roof lidar, which
measures most points); free space carved by the short-range side lidars is slightly off there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.data.av2_dataset import LIDAR_SUPERVISION
from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.image_transform import ResizeCrop
from queryocc_pl.data.keyframe_dataset import KeyframeDataset, SampleConfig, sensor_to_ego_t0
from queryocc_pl.data.nuplan_db import NuPlanKeyframe
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.frame import FrameObservation

#: PCD ``TYPE`` letter -> numpy kind.
_PCD_KINDS: Final[dict[str, str]] = {"F": "f", "I": "i", "U": "u"}
_PCD_HEADER_KEYS: Final[tuple[str, ...]] = ("FIELDS", "SIZE", "TYPE", "COUNT", "POINTS", "DATA")


def read_pcd(path: Path) -> np.ndarray:
    """Read a PCD file (``DATA binary`` or ``ascii``) as a structured array, one field per column.

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: a malformed header, an unsupported encoding (``binary_compressed``), a field
            with ``COUNT`` > 1, or a body shorter than ``POINTS`` says (file named).
    """
    if not path.is_file():
        raise InputFileMissingError(f"point cloud file is missing: {path}")
    data = path.read_bytes()
    header: dict[str, list[str]] = {}
    offset = 0
    while "DATA" not in header:
        end = data.find(b"\n", offset)
        if end < 0:
            raise QueryOccInputError(f"{path}: PCD header ends before its DATA line")
        line = data[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if line and not line.startswith("#"):
            key, *values = line.split()
            header[key.upper()] = values
    missing = [k for k in _PCD_HEADER_KEYS if k not in header]
    if missing:
        raise QueryOccInputError(f"{path}: PCD header lacks {missing}")
    fields, sizes, types, counts = header["FIELDS"], header["SIZE"], header["TYPE"], header["COUNT"]
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise QueryOccInputError(f"{path}: PCD FIELDS/SIZE/TYPE/COUNT have different lengths")
    if any(c != "1" for c in counts):
        raise QueryOccInputError(f"{path}: PCD fields with COUNT > 1 are not supported ({counts})")
    if any(t not in _PCD_KINDS for t in types):
        raise QueryOccInputError(f"{path}: unknown PCD TYPE in {types}")
    dtype = np.dtype(
        [(f, f"<{_PCD_KINDS[t]}{s}") for f, t, s in zip(fields, types, sizes, strict=True)]
    )
    n_points = int(header["POINTS"][0])
    encoding = header["DATA"][0].lower()
    if encoding == "binary":
        length = n_points * dtype.itemsize
        if len(data) - offset < length:
            raise QueryOccInputError(
                f"{path}: PCD body has {len(data) - offset} bytes, {length} expected for {n_points} points"
            )
        return np.frombuffer(data, dtype=dtype, count=n_points, offset=offset).copy()
    if encoding == "ascii":
        rows = np.loadtxt(_ascii_lines(data[offset:]), dtype=np.float64, ndmin=2)
        if rows.shape != (n_points, len(fields)):
            raise QueryOccInputError(
                f"{path}: PCD ascii body is {rows.shape}, expected ({n_points}, {len(fields)})"
            )
        out = np.empty(n_points, dtype=dtype)
        for i, name in enumerate(fields):
            out[name] = rows[:, i]
        return out
    raise QueryOccInputError(
        f"{path}: PCD DATA {encoding!r} is not supported (binary or ascii expected)"
    )


def _ascii_lines(body: bytes) -> list[str]:
    """Non-empty lines of an ascii PCD body."""
    return [line for line in body.decode("ascii").splitlines() if line.strip()]


def read_nuplan_lidar(path: Path) -> np.ndarray:
    """``(p, 3)`` float32 finite points of a merged nuPlan point cloud, in the lidar frame."""
    cloud = read_pcd(path)
    missing = [f for f in ("x", "y", "z") if f not in (cloud.dtype.names or ())]
    if missing:
        raise QueryOccInputError(f"{path}: PCD lacks field(s) {missing}")
    points = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1).astype(np.float32)
    return points[np.isfinite(points).all(axis=1)]


@dataclass(frozen=True)
class NuPlanSampleConfig(SampleConfig):
    """Per-sample options of :class:`NuPlanDataset` (the datamodule builds it from its arguments).

    Attributes:
        supervision: how queries are made; ``lidar`` is the natural source for nuPlan.
        (the others: :class:`SampleConfig`)
    """

    supervision: SupervisionConfig = LIDAR_SUPERVISION


class NuPlanDataset(KeyframeDataset):
    """Keyframes of a :class:`NuPlanIndex` as unified samples.

    Arguments as :class:`KeyframeDataset` (``index`` a :class:`NuPlanIndex`, ``config`` a
    :class:`NuPlanSampleConfig`).
    """

    default_name = "nuplan"
    root_field = "sensor_root"  # sensor_blobs

    def _add_lidar(self, frame: FrameObservation, info: NuPlanKeyframe, t0_inv: np.ndarray) -> None:
        points = read_nuplan_lidar(self.root / info.lidar_filename)
        points = points[np.linalg.norm(points, axis=1) > self.config.min_lidar_range_m]
        ego_t0_SE3_lidar = sensor_to_ego_t0(
            t0_inv, info.global_SE3_ego, self.index.ego_SE3_lidar[info.log_name]
        )
        frame.lidar_points = (
            torch.from_numpy(points) @ ego_t0_SE3_lidar[:3, :3].T + ego_t0_SE3_lidar[:3, 3]
        )
        frame.lidar_origin = ego_t0_SE3_lidar[:3, 3].clone()

    def _input_camera(self, cam: CameraInfo) -> tuple[Tensor, Tensor]:
        recorded = f"table 'camera' says {cam.width_px}x{cam.height_px} for {cam.channel}"
        h_out, w_out = self.config.image_hw
        transform = ResizeCrop.fit(cam.width_px, cam.height_px, w_out, h_out)
        return self._resized_input(cam, recorded, transform)

    def _reference_pose(self, info: NuPlanKeyframe) -> np.ndarray:
        return info.global_SE3_ego
