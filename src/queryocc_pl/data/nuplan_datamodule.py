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

from queryocc_pl.data.av2_dataset import LIDAR_SUPERVISION
from queryocc_pl.data.base_datamodule import (
    QueryOccDataModule,
    pseudolabel_cache_root,
    spread_items,
)
from queryocc_pl.data.nuplan_dataset import NuPlanDataset, NuPlanSampleConfig
from queryocc_pl.data.nuplan_db import (
    NUPLAN_CAMERAS,
    NuPlanIndex,
    build_nuplan_index,
    read_log_list,
)
from queryocc_pl.supervision.builder import SupervisionConfig


class NuPlanDataModule(QueryOccDataModule):
    """nuPlan keyframes with their temporal window, lidar and/or pseudo-labels.

    Args:
        root: the nuPlan root.
        train_db_dir, val_db_dir, test_db_dir: database folders (relative to ``root`` or
            absolute; test defaults to val).
        train_logs, val_logs, test_logs: log-name allow-lists (None = every DB of the folder).
        sensor_dir: the ``sensor_blobs`` folder (relative to ``root`` or absolute).
        keyframe_hz: keyframe rate (20 Hz lidar subsampled; 2 Hz matches nuScenes).
        pseudolabel_root: pseudo-label cache (default ``<root>/pseudolabels`` when it exists);
            one the supervision reads must hold its ``manifest.json`` (else set-up fails).
        image_size: network input ``[H, W]``.
        supervision: how queries are made (default lidar).
        max_train_samples, max_val_samples: keep only N keyframes, spread evenly over the
            split's scenes (quick runs).
        dataset_name: provenance written into each sample.
        **loader: see :class:`QueryOccDataModule`.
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
        pseudolabel_root: str | None = None,
        image_size: tuple[int, int] = (224, 704),
        supervision: SupervisionConfig = LIDAR_SUPERVISION,
        max_train_samples: int | None = None,
        max_val_samples: int | None = None,
        dataset_name: str = "nuplan",
        batch_size: int = 4,
        eval_batch_size: int = 1,
        num_workers: int = 4,
        persistent_workers: bool = True,
        pin_memory: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__(
            batch_size, eval_batch_size, num_workers, persistent_workers, pin_memory, seed
        )
        self.root = Path(root)
        self.db_dirs = {"train": train_db_dir, "val": val_db_dir, "test": test_db_dir or val_db_dir}
        self.logs = {
            "train": train_logs,
            "val": val_logs,
            "test": test_logs if test_db_dir else val_logs,
        }
        self.sensor_dir = sensor_dir
        self.keyframe_hz = keyframe_hz
        self.pseudolabel_root = pseudolabel_root
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.supervision = supervision
        self.max_train_samples = max_train_samples
        self.max_val_samples = max_val_samples
        self.dataset_name = dataset_name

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

    def _dataset(self, stage: str, limit: int | None) -> NuPlanDataset:
        config = NuPlanSampleConfig(
            image_hw=self.image_size,
            supervision=self.supervision,
            pseudolabel_root=pseudolabel_cache_root(
                self.pseudolabel_root, self.root, self.supervision
            ),
            seed=self.seed,
        )
        index = self._index(stage)
        items = spread_items(len(index.keyframes), limit)
        return NuPlanDataset(index, config, dataset_name=self.dataset_name, items=items)

    def _split_dataset(self, role: str) -> NuPlanDataset:
        limit = self.max_train_samples if role == "train" else self.max_val_samples
        return self._dataset("test" if role == "predict" else role, limit)
