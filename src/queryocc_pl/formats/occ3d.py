"""Occ3D-nuScenes on disk and its ray origins: the ``labels.npz`` reader and the RayIoU origins.

Below the data and metrics stages (both read Occ3D ground truth; the datasets put each keyframe's
RayIoU origins in the batch). For an evaluated keyframe (the reference), every keyframe of its
scene contributes the position of its LIDAR_TOP sensor expressed in the reference ego frame;
origins with |x| or |y| >= 39 m are dropped and at most 8 are kept, spread evenly (SparseOcc's
``EgoPoseDataset``). The arithmetic follows that reference step by step (float64 numpy, the other
lidar's position rounded to float32 in the reference lidar frame before the last transform), so
the origins match it bit for bit. :func:`queryocc_pl.metrics.rayiou_origins` reads the poses
through the devkit.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Final

import numpy as np

from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID

#: Origins are kept when |x| < 39 m and |y| < 39 m in the reference ego frame.
ORIGIN_MAX_ABS_XY_M: Final[float] = 39.0
#: At most this many origins per sample (``round(linspace(0, n - 1, 8))``).
MAX_RAY_ORIGINS: Final[int] = 8
OCC3D_LABEL_KEYS: Final[tuple[str, ...]] = ("semantics", "mask_lidar", "mask_camera")


def select_ray_origins(origins_ego_m: np.ndarray) -> np.ndarray:
    """Apply the |x|, |y| < 39 m filter and the 8-of-N even selection, keeping order.

    Args:
        origins_ego_m: (n, 3) candidate origins, metres, reference ego frame.

    Returns:
        (k, 3) with k <= 8, same dtype.
    """
    origins_ego_m = np.asarray(origins_ego_m)
    if origins_ego_m.ndim != 2 or origins_ego_m.shape[1] != 3:
        raise ValueError(f"origins_ego_m: expected shape (n, 3), got {origins_ego_m.shape}")
    keep = (np.abs(origins_ego_m[:, 0]) < ORIGIN_MAX_ABS_XY_M) & (
        np.abs(origins_ego_m[:, 1]) < ORIGIN_MAX_ABS_XY_M
    )
    kept = origins_ego_m[keep]
    if len(kept) > MAX_RAY_ORIGINS:
        index = np.round(np.linspace(0, len(kept) - 1, MAX_RAY_ORIGINS)).astype(np.int64)
        kept = kept[index]
    return kept


def rayiou_origins_from_poses(
    ref_index: int,
    global_SE3_ego: np.ndarray,
    ego_SE3_lidar: np.ndarray,
) -> np.ndarray:
    """RayIoU origins of one keyframe from the poses of all keyframes of its scene.

    Args:
        ref_index: index of the evaluated keyframe in the scene's keyframe list.
        global_SE3_ego: (n, 4, 4) ego pose of each keyframe (at its lidar timestamp).
        ego_SE3_lidar: (n, 4, 4) LIDAR_TOP extrinsics of each keyframe.

    Returns:
        (k, 3) float64, lidar positions in the reference ego frame, metres, after
        :func:`select_ray_origins`.
    """
    global_SE3_ego = np.asarray(global_SE3_ego, dtype=np.float64)
    ego_SE3_lidar = np.asarray(ego_SE3_lidar, dtype=np.float64)
    n = len(global_SE3_ego)
    if global_SE3_ego.shape != (n, 4, 4) or ego_SE3_lidar.shape != (n, 4, 4):
        raise ValueError(
            "global_SE3_ego, ego_SE3_lidar: expected (n, 4, 4) each, got "
            f"{global_SE3_ego.shape}, {ego_SE3_lidar.shape}"
        )
    if not 0 <= ref_index < n:
        raise ValueError(f"ref_index: {ref_index} is not a keyframe index in 0..{n - 1}")
    ref_ego_SE3_ref_lidar = ego_SE3_lidar[ref_index]
    ref_lidar_SE3_global = np.linalg.inv(global_SE3_ego[ref_index].dot(ref_ego_SE3_ref_lidar))
    candidates = []
    for index in range(n):
        if index == ref_index:
            origin_ref_lidar = np.zeros(3, dtype=np.float32)
        else:
            global_SE3_lidar = global_SE3_ego[index].dot(ego_SE3_lidar[index])
            ref_lidar_SE3_lidar = ref_lidar_SE3_global.dot(global_SE3_lidar)
            # float32 here as in the reference, so the selected origins round the same way.
            origin_ref_lidar = np.array(ref_lidar_SE3_lidar[:3, 3], dtype=np.float32)
        homogeneous = np.ones(4)
        homogeneous[:3] = origin_ref_lidar
        candidates.append(np.dot(ref_ego_SE3_ref_lidar[:3], homogeneous.T).T)
    return select_ray_origins(np.stack(candidates))


def load_occ3d_labels(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read an Occ3D ``labels.npz``: ``semantics`` uint8, ``mask_lidar``/``mask_camera`` bool.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a readable npz, lacks a key, or has a wrong shape or values.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileMissingError(f"{path}: Occ3D labels file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except Exception as error:  # zipfile/pickle/format errors all mean "not a labels.npz"
        raise QueryOccInputError(f"{path}: not a readable .npz file ({error})") from error
    shape = tuple(OCC3D_GRID.shape)
    out: dict[str, np.ndarray] = {}
    for key in OCC3D_LABEL_KEYS:
        if key not in arrays:
            raise QueryOccInputError(f"{path}: missing key {key!r}; found {sorted(arrays)}")
        array = arrays[key]
        if array.shape != shape:
            raise QueryOccInputError(
                f"{path}: key {key!r} has shape {array.shape}, expected {shape}"
            )
        if key == "semantics":
            if array.dtype.kind not in "ui" or array.min() < 0 or array.max() > 17:
                raise QueryOccInputError(
                    f"{path}: key 'semantics' must hold integer Occ3D ids 0..17, got "
                    f"{array.dtype} in [{array.min()}, {array.max()}]"
                )
            out[key] = array.astype(np.uint8)
        else:
            if array.dtype.kind not in "uib" or not np.isin(array, (0, 1)).all():
                raise QueryOccInputError(
                    f"{path}: key {key!r} must be a 0/1 mask, got {array.dtype}"
                )
            out[key] = array.astype(bool)
    return out
