"""``NuPlanDataModule``: nuPlan log databases (e.g. the NAVSIM split) read with ``sqlite3``.

Layout (the nuPlan release)::

    <root>/splits/<trainval|test|mini>/<log name>.db
    <root>/sensor_blobs/<log name>/{CAM_F0,...,CAM_L0}/<token>.jpg
    <root>/sensor_blobs/<log name>/MergedPointCloud/<token>.pcd

A split is a database folder plus an optional log-name allow-list (NAVSIM's ``navtrain`` /
``navtest`` are such lists over ``trainval`` / ``test``; give a YAML scene filter with
``log_names``, a text file or a list). nuPlan has no Occ3D ground truth: every split serves
training-style samples (lidar supervision by default).
"""

from __future__ import annotations

from typing import Any

from queryocc_pl.data.keyframe_datamodule import stage_table
from queryocc_pl.data.log_datamodule import LogDataModule
from queryocc_pl.data.nuplan_dataset import NuPlanDataset, NuPlanSampleConfig
from queryocc_pl.data.nuplan_db import (
    NUPLAN_CAMERAS,
    NuPlanIndex,
    build_nuplan_index,
)


class NuPlanDataModule(LogDataModule):
    """nuPlan keyframes with their temporal window, lidar and/or pseudo-labels.

    Args:
        root: the nuPlan root.
        train_db_dir, val_db_dir, test_db_dir: database folders (relative to ``root`` or
            absolute; test defaults to val).
        sensor_dir: the ``sensor_blobs`` folder (relative to ``root`` or absolute).
        dataset_name: provenance written into each sample.
        **kwargs: log-name allow-lists (``train_logs`` ..., None = every DB of the folder),
            ``keyframe_hz`` (20 Hz lidar subsampled), supervision (default lidar): see
            :class:`LogDataModule`; image size, pseudo-label cache, limits, bad samples, loader:
            see :class:`KeyframeDataModule`.
    """

    def __init__(
        self,
        root: str,
        train_db_dir: str = "splits/trainval",
        val_db_dir: str = "splits/trainval",
        test_db_dir: str | None = None,
        sensor_dir: str = "sensor_blobs",
        dataset_name: str = "nuplan",
        **kwargs: Any,
    ) -> None:
        super().__init__(
            root, test_split_given=test_db_dir is not None, dataset_name=dataset_name, **kwargs
        )
        self.db_dirs = stage_table(train_db_dir, val_db_dir, test_db_dir, test_db_dir is not None)
        self.sensor_dir = sensor_dir

    dataset_class = NuPlanDataset

    def _index(self, stage: str) -> NuPlanIndex:
        if not self.root.is_dir():
            raise FileNotFoundError(f"nuPlan root does not exist: {self.root}")
        db_dir = self.root / self.db_dirs[stage]  # an absolute db_dir replaces root
        index = build_nuplan_index(
            db_dir,
            self.root / self.sensor_dir,
            log_names=self._allowed_logs(stage),
            keyframe_hz=self.keyframe_hz,
            channels=NUPLAN_CAMERAS,
        )
        if not index.keyframes:
            raise ValueError(
                f"nuPlan {db_dir} ({stage}) has no keyframe with all {len(NUPLAN_CAMERAS)} cameras"
            )
        return index

    def _sample_config(self, role: str) -> NuPlanSampleConfig:
        return NuPlanSampleConfig(**self._sample_options(self.root, role))
