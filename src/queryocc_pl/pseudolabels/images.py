"""The images a pseudo-label run covers: keyframe cameras with their calibration.

:class:`ImageRecord` is one keyframe camera of any dataset; :func:`select_images` lists those of
nuScenes through the devkit (:mod:`queryocc_pl.pseudolabels.dataset_images` lists any
datamodule's, Argoverse 2, nuPlan and rig logs included).

A rig-log camera may be recorded through a distorting lens; the datasets undistort its image to
the pinhole image of the recorded ``K`` before anything else sees it, so a pseudo-label must be
made on that image too: :func:`read_record_rgb` is the one image read of the providers that
decode images themselves (DINOv3, Metric3D), and :func:`refuse_distorted` stops those that hand a
file path to their library (GroundedSAM, GroundedSAM 2).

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
from jaxtyping import UInt8

from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.image_transform import read_rgb
from queryocc_pl.data.nuscenes_index import (
    NUSCENES_CAMERAS,
    NuScenesIndex,
    build_nuscenes_index,
    load_nuscenes,
)
from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.geometry.undistortion import CameraLens


class PrepError(RuntimeError):
    """A user-facing error of ``queryocc-prep``: bad input, missing package, weights or file."""


#: the dataset kinds ``queryocc-prep`` lists images of (and records in a cache's manifest)
DATASET_KINDS: Final[tuple[str, ...]] = ("nuscenes", "av2", "nuplan", "rig")


@dataclass(frozen=True)
class KeyframeLidar:
    """The keyframe's own lidar sweep, for providers that project it (AV2, nuPlan, rig logs).

    Attributes:
        kind: how the file is read: ``av2`` (a sweep feather, both lidars merged in the ego
            frame), ``nuplan`` (a merged ``.pcd`` in the lidar frame) or ``rig`` (a rig log's
            ``lidar/<timestamp_ns>.npy`` in the lidar frame).
        filename: the sweep, relative to the dataset's image root.
        world_SE3_lidar: ``(4, 4)`` float64 pose of the points' frame at the sweep time.
        origins_lidar: ``(k, 3)`` where the lidars sit in the points' frame (AV2: the up and the
            down lidar; nuPlan, rig: the lidar's origin), for the ego-body filter.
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
            nuPlan / rig-log keyframe record).
        camera: the camera (``filename`` = cache key, intrinsics px, ``ego_SE3_cam``, and
            ``world_SE3_ego`` at the image timestamp).
        lidar_token: nuScenes: the keyframe's LIDAR_TOP ``sample_data`` token (start of the
            sweep chain); None for the other datasets.
        lidar: AV2 / nuPlan / rig: the keyframe's sweep; None for nuScenes (its sweeps come
            from the devkit through ``lidar_token``).
        lens: rig logs: the camera's lens; the labelled image is the recorded one undistorted
            by it (``camera.intrinsics`` is that image's ``K``). None: a pinhole image.
    """

    keyframe: Any
    camera: CameraInfo
    lidar_token: str | None = None
    lidar: KeyframeLidar | None = None
    lens: CameraLens | None = None

    @property
    def rel(self) -> str:
        """The cache key: image path relative to the dataroot."""
        return self.camera.filename

    @property
    def is_distorted(self) -> bool:
        """Whether the recorded image must be undistorted before it is labelled."""
        return self.lens is not None and self.lens.is_distorted


def read_record_rgb(dataroot: str | Path, record: ImageRecord) -> UInt8[np.ndarray, "h w 3"]:
    """The ``(h, w, 3)`` uint8 RGB image a provider labels: the file below ``dataroot``,
    undistorted by the record's lens when it distorts (the pinhole image of
    ``record.camera.intrinsics``, as the rig-log dataset reads it).

    Raises:
        ImageReadError: a missing or corrupt file (named).
        PrepError: the image is not the size its lens is calibrated for.
    """
    path = Path(dataroot) / record.camera.filename
    image = read_rgb(path)
    if not record.is_distorted:
        return image
    assert record.lens is not None
    try:
        return record.lens.undistort(image)
    except QueryOccInputError as err:
        raise PrepError(f"{path} (camera {record.camera.channel!r}): {err}") from err


def refuse_distorted(images: Sequence[ImageRecord], provider: str) -> None:
    """Stop before any work when a provider that reads image files by path (its library
    decodes them) would label a distorted camera: its labels would not line up with the
    undistorted image the datasets read.

    Raises:
        PrepError: naming the provider and the first distorted cameras.
    """
    distorted = sorted(
        {(r.camera.channel, r.lens.model) for r in images if r.is_distorted and r.lens}
    )
    if distorted:
        named = ", ".join(f"{channel} ({model})" for channel, model in distorted[:4])
        raise PrepError(
            f"--provider {provider} reads image files through its own library and cannot "
            f"undistort them; the cameras {named} are recorded through distorting lenses. "
            "Label them with a provider that reads the undistorted image (depth: lidar, "
            "metric3d; vfm: dinov3), or undistort the rig log's images and record them as "
            "model: pinhole"
        )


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
