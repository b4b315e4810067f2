"""The keyframe images of a datamodule (nuScenes, Argoverse 2, nuPlan, rig logs), for
``queryocc-prep``.

A pseudo-label cache is keyed by ``CameraInfo.filename``, so the images to label are taken from
the datamodule's own keyframe index (:meth:`KeyframeDataModule.keyframe_index`): the very
keyframes and cameras its datasets read, of every stage asked for (duplicates — a test stage
that falls back to the validation one — listed once). The temporal window of a sample reaches
neighbouring keyframes of the whole index, so the whole index is listed, not only the
``max_*_samples`` items.

nuScenes goes through the devkit (:func:`~queryocc_pl.pseudolabels.images.select_images`), whose
sweep chain the lidar depth provider follows; AV2, nuPlan and rig-log records carry their
keyframe's own sweep (:class:`~queryocc_pl.pseudolabels.images.KeyframeLidar`) instead. A rig-log
record also carries its camera's lens, so the providers label the undistorted image the rig-log
dataset reads (:func:`~queryocc_pl.pseudolabels.images.read_record_rgb`).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from queryocc_pl.data.av2_datamodule import AV2DataModule
from queryocc_pl.data.av2_index import AV2Index
from queryocc_pl.data.keyframe_datamodule import KeyframeDataModule
from queryocc_pl.data.nuplan_datamodule import NuPlanDataModule
from queryocc_pl.data.nuplan_db import NuPlanIndex
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.data.nuscenes_index import NuScenesIndex
from queryocc_pl.data.rig_log_datamodule import RigLogDataModule
from queryocc_pl.data.rig_log_index import RigLogIndex
from queryocc_pl.errors import ConfigError
from queryocc_pl.formats.nuscenes_splits import split_scenes
from queryocc_pl.pseudolabels.images import (
    DatasetSelection,
    ImageRecord,
    KeyframeLidar,
    PrepError,
    select_images,
)

log = logging.getLogger(__name__)

#: the stages of a keyframe datamodule (``--stage all``)
STAGES: Final[tuple[str, ...]] = ("train", "val", "test")
#: the cache folder a datamodule opens by default, below its dataset root
DEFAULT_CACHE_FOLDER: Final[str] = "pseudolabels"


@dataclass
class DatasetImages:
    """The images of one run and what the providers need besides them.

    Attributes:
        kind: ``nuscenes``, ``av2``, ``nuplan`` or ``rig`` (recorded as the cache's
            ``dataset``).
        image_root: the folder the images' ``filename`` (and AV2/nuPlan/rig lidar files) are
            relative to: the nuScenes dataroot, the AV2 or rig-log root, nuPlan's
            ``sensor_blobs``.
        images: keyframe cameras in index order (stage, log or scene, keyframe, camera).
        nusc: nuScenes: the loaded devkit (sweep chain, lidarseg); None otherwise.
        nuscenes_index: nuScenes: the keyframes (``import gaussianflowocc``); None otherwise.
    """

    kind: str
    image_root: Path
    images: list[ImageRecord]
    nusc: Any = None
    nuscenes_index: NuScenesIndex | None = None

    @property
    def dataroot(self) -> Path:
        """The image root (the providers' ``dataroot`` argument)."""
        return self.image_root

    @classmethod
    def from_selection(cls, selection: DatasetSelection) -> DatasetImages:
        """The images of a nuScenes devkit selection."""
        return cls(
            "nuscenes", selection.dataroot, selection.images, selection.nusc, selection.index
        )


def datamodule_kind(datamodule: Any) -> str:
    """``nuscenes``, ``av2``, ``nuplan`` or ``rig``: the dataset format ``datamodule`` reads.

    Raises:
        PrepError: not one of the keyframe datamodules (a mixture: choose one of its datasets).
    """
    for cls, kind in (
        (NuScenesDataModule, "nuscenes"),
        (AV2DataModule, "av2"),
        (NuPlanDataModule, "nuplan"),
        (RigLogDataModule, "rig"),
    ):
        if isinstance(datamodule, cls):
            return kind
    raise PrepError(
        f"{type(datamodule).__name__} is not a nuScenes, AV2, nuPlan or rig-log datamodule; "
        "queryocc-prep labels the images of one of those"
    )


def dataset_root(datamodule: KeyframeDataModule) -> Path:
    """The folder the datamodule's default cache lies in (nuScenes ``dataroot``, else ``root``)."""
    if isinstance(datamodule, NuScenesDataModule):
        return Path(datamodule.dataroot)
    return Path(datamodule.root)  # type: ignore[attr-defined]


def default_cache(datamodule: KeyframeDataModule) -> Path:
    """The cache the datamodule reads without a setting: its ``pseudolabel_root``, else
    ``<dataset root>/pseudolabels`` (``data.base_datamodule.pseudolabel_cache_root``)."""
    if datamodule.pseudolabel_root is not None:
        return Path(datamodule.pseudolabel_root)
    return dataset_root(datamodule) / DEFAULT_CACHE_FOLDER


def _unique(values: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(values))


def datamodule_images(
    datamodule: KeyframeDataModule,
    stages: Sequence[str] = STAGES,
    limit: int | None = None,
    skip_missing: bool = False,
) -> DatasetImages:
    """The keyframe camera images of ``stages`` of ``datamodule``, each image once.

    Args:
        datamodule: a nuScenes, AV2, nuPlan or rig-log datamodule (constructed, not set up).
        stages: any of ``train``, ``val``, ``test``.
        limit: keep only the first ``limit`` images.
        skip_missing: AV2 / nuPlan: leave out (with a warning) a stage whose split or database
            folder does not exist; rig logs: a stage without logs or keyframes (no or an empty
            list in ``splits.json``) (``--stage`` not given: "every stage the data has").

    Raises:
        PrepError: an unknown stage, a non-positive ``limit``, a datamodule of another kind, a
            stage that cannot be listed, or no stage at all with ``skip_missing``.
    """
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise PrepError(f"--stage {unknown}: expected one of {[*STAGES, 'all']}")
    if limit is not None and limit < 1:
        raise PrepError(f"--limit must be >= 1, got {limit}")
    kind = datamodule_kind(datamodule)
    if isinstance(datamodule, NuScenesDataModule):
        root = Path(datamodule.dataroot)
        scenes = _unique(s for st in stages for s in split_scenes(root, datamodule.splits[st]))
        selection = select_images(root, datamodule.version, scenes=scenes, limit=limit)
        return DatasetImages.from_selection(selection)
    records: dict[str, ImageRecord] = {}
    image_root: Path | None = None
    listed_stages: dict[tuple[str, str], str] = {}
    left_out: list[str] = []
    for stage in _unique(stages):
        # a stage that reads what an earlier one read (test falling back to val) is not rebuilt
        if listed_stages.setdefault(_stage_key(datamodule, stage), stage) != stage:
            continue
        try:
            index = datamodule.keyframe_index(stage)
        except FileNotFoundError as err:
            if not skip_missing:
                raise PrepError(f"{kind} {stage} stage: {err}") from err
            log.warning("queryocc-prep: %s %s stage left out: %s", kind, stage, err)
            left_out.append(f"{stage}: {err}")
            continue
        except ConfigError as err:  # rig logs: a stage splits.json leaves empty or out
            if not (skip_missing and isinstance(datamodule, RigLogDataModule)):
                raise PrepError(f"{kind} {stage} stage: {err}") from err
            log.warning("queryocc-prep: %s %s stage left out: %s", kind, stage, err)
            left_out.append(f"{stage}: {err}")
            continue
        except (ValueError, OSError) as err:  # a wrong root, split or log list: named there
            raise PrepError(f"{kind} {stage} stage: {err}") from err
        if isinstance(index, AV2Index):
            image_root, listed = Path(index.root), av2_images(index)
        elif isinstance(index, RigLogIndex):
            image_root, listed = Path(index.root), rig_images(index)
        else:
            image_root, listed = Path(index.sensor_root), nuplan_images(index)
        for record in listed:
            records.setdefault(record.rel, record)
    images = list(records.values())
    if image_root is None:
        reasons = f" ({'; '.join(left_out)})" if left_out else ""
        raise PrepError(f"{kind}: none of the stages {list(stages)} has a split{reasons}")
    return DatasetImages(kind, image_root, images[:limit] if limit else images)


def _stage_key(datamodule: KeyframeDataModule, stage: str) -> tuple[str, str]:
    """What the index of ``stage`` is built from: its split (AV2) or database folder (nuPlan)
    and its log allow-list; a rig-log stage's logs may come from ``splits.json``, so each of its
    stages is listed (the records are deduplicated)."""
    if isinstance(datamodule, RigLogDataModule):
        return stage, ""
    split = getattr(datamodule, "splits", None) or getattr(datamodule, "db_dirs", {})
    logs = getattr(datamodule, "logs", {})
    return str(split.get(stage)), repr(logs.get(stage))


def av2_images(index: AV2Index) -> list[ImageRecord]:
    """The ring-camera images of every keyframe of ``index``, with the keyframe's sweep: points
    in the ego frame at the sweep time (``city_SE3_ego``), the up and the down lidar as origins."""
    out = []
    for info in index.keyframes:
        lidar = KeyframeLidar(
            kind="av2",
            filename=info.lidar_filename,
            world_SE3_lidar=info.city_SE3_ego,
            origins_lidar=np.asarray(index.ego_SE3_lidars[info.log_id][:, :3, 3]),
        )
        out.extend(ImageRecord(info, cam, lidar=lidar) for cam in info.cameras)
    return out


def nuplan_images(index: NuPlanIndex) -> list[ImageRecord]:
    """The camera images of every keyframe of ``index``, with the keyframe's merged point cloud
    (in the frame of the log's ``lidar`` row, whose origin is every point's origin)."""
    out = []
    for info in index.keyframes:
        lidar = KeyframeLidar(
            kind="nuplan",
            filename=info.lidar_filename,
            world_SE3_lidar=info.global_SE3_ego @ index.ego_SE3_lidar[info.log_name],
            origins_lidar=np.zeros((1, 3)),
        )
        out.extend(ImageRecord(info, cam, lidar=lidar) for cam in info.cameras)
    return out


def rig_images(index: RigLogIndex) -> list[ImageRecord]:
    """The camera images of every keyframe of ``index``, each with its lens (the providers label
    the undistorted image) and the keyframe's sweep when it has one: points in the lidar frame,
    ``world_SE3_lidar`` at the sweep's own time, every point's origin at the lidar."""
    out = []
    for info in index.keyframes:
        lidar = None
        if info.lidar_filename is not None and info.lidar_world_SE3_ego is not None:
            lidar = KeyframeLidar(
                kind="rig",
                filename=info.lidar_filename,
                world_SE3_lidar=info.lidar_world_SE3_ego @ index.ego_SE3_lidar[info.log_id],
                origins_lidar=np.zeros((1, 3)),
            )
        out.extend(
            ImageRecord(info, cam, lidar=lidar, lens=index.lens(cam)) for cam in info.cameras
        )
    return out
