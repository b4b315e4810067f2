"""RayIoU ray origins of a nuScenes keyframe read through the devkit.

The protocol itself (which lidar positions, the 39 m filter, the 8-of-N selection) and the Occ3D
``labels.npz`` reader are in :mod:`queryocc_pl.formats.occ3d`, below the data stage.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.formats.occ3d import rayiou_origins_from_poses
from queryocc_pl.geometry.se3 import unit_quaternion_wxyz

if TYPE_CHECKING:
    from nuscenes.nuscenes import NuScenes

LIDAR_CHANNEL: Final[str] = "LIDAR_TOP"


def _pose_matrix(nusc: NuScenes, table: str, token: str) -> np.ndarray:
    """``(4, 4)`` of a ``calibrated_sensor`` / ``ego_pose`` record; a quaternion that is not
    unit raises naming the record and (for a devkit object) its table file."""
    from nuscenes.utils.geometry_utils import transform_matrix
    from pyquaternion import Quaternion

    record = nusc.get(table, token)
    what = f"{table} {token}"
    if hasattr(nusc, "dataroot"):
        what += f" in {Path(nusc.dataroot) / nusc.version / f'{table}.json'}"
    return transform_matrix(
        record["translation"], Quaternion(unit_quaternion_wxyz(record["rotation"], what))
    )


def rayiou_origins(nusc: NuScenes, sample_token: str) -> Tensor:
    """RayIoU origins of a nuScenes keyframe through the devkit.

    Args:
        nusc: a loaded ``NuScenes`` (any object with the devkit's ``get(table, token)``).
        sample_token: the evaluated keyframe.

    Returns:
        (k, 3) float64 tensor, metres, ego frame of the keyframe (k <= 8).
    """
    sample = nusc.get("sample", sample_token)
    scene = nusc.get("scene", sample["scene_token"])
    global_SE3_ego, ego_SE3_lidar, tokens = [], [], []
    token = scene["first_sample_token"]
    while token:
        keyframe = nusc.get("sample", token)
        lidar = nusc.get("sample_data", keyframe["data"][LIDAR_CHANNEL])
        ego_SE3_lidar.append(
            _pose_matrix(nusc, "calibrated_sensor", lidar["calibrated_sensor_token"])
        )
        global_SE3_ego.append(_pose_matrix(nusc, "ego_pose", lidar["ego_pose_token"]))
        tokens.append(token)
        token = keyframe["next"]
    if sample_token not in tokens:
        raise ValueError(f"sample {sample_token}: not found in its scene {scene['name']!r}")
    origins = rayiou_origins_from_poses(
        tokens.index(sample_token), np.stack(global_SE3_ego), np.stack(ego_SE3_lidar)
    )
    return torch.from_numpy(origins)
