"""``AV2DataModule``: the Argoverse 2 Sensor dataset through the ``av2`` API.

Splits are the release's folders (``train/``, ``val/``, ``test/`` of log ids), optionally narrowed
by a log allow-list (a list of ids, or a text/YAML file of them, see
:func:`~queryocc_pl.data.nuplan_db.read_log_list`). AV2 has no Occ3D ground truth, so every split
serves training-style samples (lidar supervision by default, semantics/VFM where the pseudo-label
cache has them); the model's loss masks the terms whose targets are absent.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from queryocc_pl.data.av2_dataset import LIDAR_SUPERVISION, AV2Dataset, AV2SampleConfig
from queryocc_pl.data.av2_index import AV2_RING_CAMERAS, AV2Index, build_av2_index
from queryocc_pl.data.keyframe_datamodule import KeyframeDataModule, stage_table
from queryocc_pl.data.nuplan_db import read_log_list
from queryocc_pl.supervision.builder import SupervisionConfig


class AV2DataModule(KeyframeDataModule):
    """Argoverse 2 Sensor keyframes with their temporal window, lidar and/or pseudo-labels.

    Args:
        root: folder holding the split folders ``train/``, ``val/``, ``test/``.
        train_split, val_split, test_split: split folder names (test defaults to val).
        train_logs, val_logs, test_logs: optional log allow-lists (ids or a list file).
        keyframe_hz: keyframe rate (10 Hz sweeps subsampled; 2 Hz matches nuScenes).
        horizon_fraction: where the principal-point row lands in the crop (see ``av2_dataset``).
        supervision: how queries are made (default lidar).
        dataset_name: provenance written into each sample.
        **kwargs: the shared arguments (image size, pseudo-label cache, limits, bad samples,
            loader): see :class:`KeyframeDataModule`.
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
        horizon_fraction: float = 0.3,
        supervision: SupervisionConfig = LIDAR_SUPERVISION,
        dataset_name: str = "av2",
        **kwargs: Any,
    ) -> None:
        super().__init__(supervision=supervision, dataset_name=dataset_name, **kwargs)
        self.root = Path(root)
        self.splits = stage_table(train_split, val_split, test_split, test_split is not None)
        self.logs = stage_table(train_logs, val_logs, test_logs, test_split is not None)
        self.keyframe_hz = keyframe_hz
        self.horizon_fraction = horizon_fraction

    dataset_class = AV2Dataset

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

    def _sample_config(self, role: str) -> AV2SampleConfig:
        options = self._sample_options(self.root, role)
        return AV2SampleConfig(**options, horizon_fraction=self.horizon_fraction)
