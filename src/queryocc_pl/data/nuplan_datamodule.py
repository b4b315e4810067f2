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

from pathlib import Path
from typing import Any

from queryocc_pl.data.av2_dataset import LIDAR_SUPERVISION
from queryocc_pl.data.keyframe_datamodule import KeyframeDataModule, stage_table
from queryocc_pl.data.nuplan_dataset import NuPlanDataset, NuPlanSampleConfig
from queryocc_pl.data.nuplan_db import (
    NUPLAN_CAMERAS,
    NuPlanIndex,
    build_nuplan_index,
    read_log_list,
)
from queryocc_pl.supervision.builder import SupervisionConfig


class NuPlanDataModule(KeyframeDataModule):
    """nuPlan keyframes with their temporal window, lidar and/or pseudo-labels.

    Args:
        root: the nuPlan root.
        train_db_dir, val_db_dir, test_db_dir: database folders (relative to ``root`` or
            absolute; test defaults to val).
        train_logs, val_logs, test_logs: log-name allow-lists (None = every DB of the folder).
        sensor_dir: the ``sensor_blobs`` folder (relative to ``root`` or absolute).
        keyframe_hz: keyframe rate (20 Hz lidar subsampled; 2 Hz matches nuScenes).
        supervision: how queries are made (default lidar).
        dataset_name: provenance written into each sample.
        **kwargs: the shared arguments (image size, pseudo-label cache, limits, bad samples,
            loader): see :class:`KeyframeDataModule`.
    """

    def __init__(
        self,
        root: str,
        train_db_dir: str = "splits/trainval",
        val_db_dir: str = "splits/trainval",
        test_db_dir: str | None = None,
        train_logs: str | list[str] | None = None,
        val_logs: str | list[str] | None = None,
        test_logs: str | list[str] | None = None,
        sensor_dir: str = "sensor_blobs",
        keyframe_hz: float = 2.0,
        supervision: SupervisionConfig = LIDAR_SUPERVISION,
        dataset_name: str = "nuplan",
        **kwargs: Any,
    ) -> None:
        super().__init__(supervision=supervision, dataset_name=dataset_name, **kwargs)
        self.root = Path(root)
        self.db_dirs = stage_table(train_db_dir, val_db_dir, test_db_dir, test_db_dir is not None)
        self.logs = stage_table(train_logs, val_logs, test_logs, test_db_dir is not None)
        self.sensor_dir = sensor_dir
        self.keyframe_hz = keyframe_hz

    dataset_class = NuPlanDataset

    def _index(self, stage: str) -> NuPlanIndex:
        if not self.root.is_dir():
            raise FileNotFoundError(f"nuPlan root does not exist: {self.root}")
        logs = self.logs[stage]
        db_dir = self.root / self.db_dirs[stage]  # an absolute db_dir replaces root
        index = build_nuplan_index(
            db_dir,
            self.root / self.sensor_dir,
            log_names=read_log_list(logs) if logs is not None else None,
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
