"""``AV2DataModule``: the Argoverse 2 Sensor dataset through the ``av2`` API.

Splits are the release's folders (``train/``, ``val/``, ``test/`` of log ids), optionally narrowed
by a log allow-list (a list of ids, or a text/YAML file of them, see
:func:`~queryocc_pl.data.nuplan_db.read_log_list`). AV2 has no Occ3D ground truth, so every split
serves training-style samples (lidar supervision by default, semantics/VFM where the pseudo-label
cache has them); the model's loss masks the terms whose targets are absent.
"""

from __future__ import annotations

from pathlib import Path

from queryocc_pl.data.av2_dataset import LIDAR_SUPERVISION, AV2Dataset, AV2SampleConfig
from queryocc_pl.data.av2_index import AV2_RING_CAMERAS, AV2Index, build_av2_index
from queryocc_pl.data.base_datamodule import (
    QueryOccDataModule,
    pseudolabel_cache_root,
    spread_items,
)
from queryocc_pl.data.nuplan_db import read_log_list
from queryocc_pl.supervision.builder import SupervisionConfig


class AV2DataModule(QueryOccDataModule):
    """Argoverse 2 Sensor keyframes with their temporal window, lidar and/or pseudo-labels.

    Args:
        root: folder holding the split folders ``train/``, ``val/``, ``test/``.
        train_split, val_split, test_split: split folder names (test defaults to val).
        train_logs, val_logs, test_logs: optional log allow-lists (ids or a list file).
        keyframe_hz: keyframe rate (10 Hz sweeps subsampled; 2 Hz matches nuScenes).
        pseudolabel_root: pseudo-label cache (default ``<root>/pseudolabels`` when it exists);
            one the supervision reads must hold its ``manifest.json`` (else set-up fails).
        image_size: network input ``[H, W]``.
        supervision: how queries are made (default lidar).
        horizon_fraction: where the principal-point row lands in the crop (see ``av2_dataset``).
        max_train_samples, max_val_samples: keep only N keyframes, spread evenly over the
            split's scenes (quick runs).
        dataset_name: provenance written into each sample.
        **loader: see :class:`QueryOccDataModule`.
    """

    def __init__(
        self,
        root: str,
        train_split: str = "train",
        val_split: str = "val",
        test_split: str | None = None,
        train_logs: str | list[str] | None = None,
        val_logs: str | list[str] | None = None,
        test_logs: str | list[str] | None = None,
        keyframe_hz: float = 2.0,
        pseudolabel_root: str | None = None,
        image_size: tuple[int, int] = (224, 704),
        supervision: SupervisionConfig = LIDAR_SUPERVISION,
        horizon_fraction: float = 0.3,
        max_train_samples: int | None = None,
        max_val_samples: int | None = None,
        dataset_name: str = "av2",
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
        self.splits = {"train": train_split, "val": val_split, "test": test_split or val_split}
        self.logs = {
            "train": train_logs,
            "val": val_logs,
            "test": test_logs if test_split else val_logs,
        }
        self.keyframe_hz = keyframe_hz
        self.pseudolabel_root = pseudolabel_root
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.supervision = supervision
        self.horizon_fraction = horizon_fraction
        self.max_train_samples = max_train_samples
        self.max_val_samples = max_val_samples
        self.dataset_name = dataset_name

    def _index(self, stage: str) -> AV2Index:
        logs = self.logs[stage]
        index = build_av2_index(
            self.root,
            self.splits[stage],
            log_ids=read_log_list(logs) if logs is not None else None,
            keyframe_hz=self.keyframe_hz,
            cameras=AV2_RING_CAMERAS,
        )
        if not index.keyframes:
            raise ValueError(
                f"AV2 split {self.splits[stage]!r} of {self.root} has no keyframe with all ring cameras"
            )
        return index

    def _dataset(self, stage: str, limit: int | None) -> AV2Dataset:
        config = AV2SampleConfig(
            image_hw=self.image_size,
            supervision=self.supervision,
            pseudolabel_root=pseudolabel_cache_root(
                self.pseudolabel_root, self.root, self.supervision
            ),
            seed=self.seed,
            horizon_fraction=self.horizon_fraction,
        )
        index = self._index(stage)
        items = spread_items(len(index.keyframes), limit)
        return AV2Dataset(index, config, dataset_name=self.dataset_name, items=items)

    def _split_dataset(self, role: str) -> AV2Dataset:
        limit = self.max_train_samples if role == "train" else self.max_val_samples
        return self._dataset("test" if role == "predict" else role, limit)
