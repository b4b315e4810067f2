"""The images a pseudo-label run covers: keyframe cameras with their calibration.

:class:`ImageRecord` is one keyframe camera of any dataset; :func:`select_images` lists those of
nuScenes through the devkit (:mod:`queryocc_pl.pseudolabels.dataset_images` lists any
datamodule's, Argoverse 2 and nuPlan included).

The cache is keyed by each image's path relative to the dataset's image root
(``CameraInfo.filename``), which is exactly what the datasets read back. Only keyframe images are
enumerated: training reads pseudo-labels of keyframe cameras only.

Scenes are chosen by a devkit split name (``nuscenes.utils.splits.create_splits_scenes``, e.g.
``train``, ``val``, ``mini_train``) or an explicit list, never both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.nuscenes_index import (
    NUSCENES_CAMERAS,
    NuScenesIndex,
    build_nuscenes_index,
    load_nuscenes,
)


class PrepError(RuntimeError):
    """A user-facing error of ``queryocc-prep``: bad input, missing package, weights or file."""


#: the dataset kinds ``queryocc-prep`` lists images of (and records in a cache's manifest)
DATASET_KINDS: Final[tuple[str, ...]] = ("nuscenes", "av2", "nuplan")


@dataclass(frozen=True)
class KeyframeLidar:
    """The keyframe's own lidar sweep, for providers that project it (AV2, nuPlan).

    Attributes:
        kind: how the file is read: ``av2`` (a sweep feather, both lidars merged in the ego
            frame) or ``nuplan`` (a merged ``.pcd`` in the lidar frame).
        filename: the sweep, relative to the dataset's image root.
        world_SE3_lidar: ``(4, 4)`` float64 pose of the points' frame at the sweep time.
        origins_lidar: ``(k, 3)`` where the lidars sit in the points' frame (AV2: the up and the
            down lidar; nuPlan: the merged lidar's origin), for the ego-body filter.
    """

    kind: str
    filename: str
    world_SE3_lidar: np.ndarray
    origins_lidar: np.ndarray


@dataclass(frozen=True)
class ImageRecord:
    """One keyframe camera image and what a provider needs to label it.

    Attributes:
        keyframe: the keyframe it belongs to (nuScenes
            :class:`~queryocc_pl.data.nuscenes_index.KeyframeInfo`, or the AV2 /
            nuPlan keyframe record).
        camera: the camera (``filename`` = cache key, intrinsics px, ``ego_SE3_cam``, and
            ``world_SE3_ego`` at the image timestamp).
        lidar_token: nuScenes: the keyframe's LIDAR_TOP ``sample_data`` token (start of the
            sweep chain); None for the other datasets.
        lidar: AV2 / nuPlan: the keyframe's sweep; None for nuScenes (its sweeps come from the
            devkit through ``lidar_token``).
    """

    keyframe: Any
    camera: CameraInfo
    lidar_token: str | None = None
    lidar: KeyframeLidar | None = None

    @property
    def rel(self) -> str:
        """The cache key: image path relative to the dataroot."""
        return self.camera.filename


@dataclass
class DatasetSelection:
    """A loaded devkit, its keyframe index and the selected images (in index order)."""

    nusc: Any
    index: NuScenesIndex
    images: list[ImageRecord]

    @property
    def dataroot(self) -> Path:
        return Path(self.index.dataroot)


def resolve_scenes(
    nusc: Any, split: str | None = None, scenes: Sequence[str] | None = None
) -> list[str] | None:
    """Scene names of a devkit split or an explicit list; ``None`` means every scene.

    Raises:
        PrepError: both or an unknown split given.
    """
    if split is not None and scenes:
        raise PrepError("give either --split or --scenes, not both")
    if scenes:
        return list(scenes)
    if split is None:
        return None
    from nuscenes.utils.splits import create_splits_scenes

    splits = create_splits_scenes()
    if split not in splits:
        raise PrepError(f"unknown nuScenes split {split!r}; expected one of {sorted(splits)}")
    available = {s["name"] for s in nusc.scene}
    # A split of trainval lists scenes absent from a partial download; keep only those present,
    # but an empty intersection is a wrong --version/--split pair, not an empty job.
    chosen = [name for name in splits[split] if name in available]
    if not chosen:
        raise PrepError(
            f"split {split!r} has no scene in {nusc.dataroot} ({nusc.version}); "
            f"check --version (e.g. mini_train/mini_val go with v1.0-mini)"
        )
    return chosen


def select_images(
    dataroot: str | Path,
    version: str,
    split: str | None = None,
    scenes: Sequence[str] | None = None,
    limit: int | None = None,
    cameras: tuple[str, ...] = NUSCENES_CAMERAS,
) -> DatasetSelection:
    """Load nuScenes and list the keyframe camera images of the chosen scenes.

    Args:
        dataroot, version: as for ``NuScenes(version, dataroot)``.
        split, scenes: a devkit split name or explicit scene names (default: all scenes).
        limit: keep only the first ``limit`` images (index order: scene, keyframe, camera).
        cameras: camera channels per keyframe.

    Raises:
        PrepError: missing tables, unknown split or scene, or a non-positive ``limit``.
    """
    if limit is not None and limit < 1:
        raise PrepError(f"--limit must be >= 1, got {limit}")
    try:
        nusc = load_nuscenes(dataroot, version)
    except FileNotFoundError as err:
        raise PrepError(str(err)) from err
    scene_names = resolve_scenes(nusc, split, scenes)
    try:
        index = build_nuscenes_index(nusc, scene_names, cameras)
    except ValueError as err:
        raise PrepError(str(err)) from err
    images: list[ImageRecord] = []
    for info in index.keyframes:
        lidar_token = nusc.get("sample", info.token)["data"]["LIDAR_TOP"]
        images.extend(ImageRecord(info, cam, lidar_token) for cam in info.cameras)
    if limit is not None:
        images = images[:limit]
    return DatasetSelection(nusc=nusc, index=index, images=images)


def scaled_size(height_px: int, width_px: int, scale: float) -> tuple[int, int]:
    """``(h, w)`` of an image resized by ``scale`` (rounded, at least 1 px)."""
    if not 0 < scale <= 1:
        raise PrepError(f"--scale must be in (0, 1], got {scale}")
    return max(1, round(height_px * scale)), max(1, round(width_px * scale))


def scaled_intrinsics(
    intrinsics: np.ndarray, image_hw: tuple[int, int], out_hw: tuple[int, int]
) -> np.ndarray:
    """``(3, 3)`` intrinsics of an image resized from ``image_hw`` to ``out_hw`` (float64, px).

    Matches ``geometry.scale_crop_intrinsics`` with the per-axis ratio ``out / image`` (pixel
    centres at ``+0.5``: a resize scales the continuous coordinate, principal point included).
    """
    out = np.array(intrinsics, dtype=np.float64, copy=True)
    out[0, :] *= out_hw[1] / image_hw[1]
    out[1, :] *= out_hw[0] / image_hw[0]
    return out
