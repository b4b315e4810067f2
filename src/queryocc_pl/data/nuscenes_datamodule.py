"""``NuScenesDataModule``: real nuScenes (trainval, mini) and simtown through the devkit.

Splits are scene lists: for real nuScenes the devkit's official splits (``train``, ``val``,
``mini_train``, ``mini_val``, ...); for a dataroot that ships a ``splits.json`` (simtown writes
one) the names in that file take precedence.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Literal

from queryocc_pl.data.base_datamodule import (
    QueryOccDataModule,
    pseudolabel_cache_root,
    spread_items,
)
from queryocc_pl.data.nuscenes_dataset import NuScenesDataset, NuScenesSampleConfig
from queryocc_pl.data.nuscenes_index import NuScenesIndex, build_nuscenes_index, load_nuscenes
from queryocc_pl.supervision.builder import SupervisionConfig

log = logging.getLogger(__name__)


def split_scenes(dataroot: Path, split: str) -> list[str]:
    """Scene names of ``split``: ``<dataroot>/splits.json`` first, else the devkit's splits."""
    splits_file = dataroot / "splits.json"
    if splits_file.is_file():
        splits = json.loads(splits_file.read_text())
        if split in splits:
            return list(splits[split])
    from nuscenes.utils.splits import create_splits_scenes

    official = create_splits_scenes(verbose=False)
    if split not in official:
        known = sorted(official) + (
            sorted(json.loads(splits_file.read_text())) if splits_file.is_file() else []
        )
        raise ValueError(f"unknown split {split!r} for {dataroot}; known splits: {known}")
    return list(official[split])


class NuScenesDataModule(QueryOccDataModule):
    """nuScenes-format data: keyframes, their temporal window, pseudo-labels and/or lidar.

    Args:
        dataroot: folder holding ``<version>/`` tables, ``samples/``, ``sweeps/``.
        version: ``v1.0-trainval``, ``v1.0-mini``, ``v1.0-simtown``...
        train_split, val_split, test_split: split names (see :func:`split_scenes`).
        pseudolabel_root: pseudo-label cache folder (default ``<dataroot>/pseudolabels``); one
            the supervision reads must hold its ``manifest.json`` (else set-up fails).
        occ3d_root: Occ3D ``gts`` folder (default ``<dataroot>/gts``).
        image_size: network input ``[H, W]``.
        supervision: how queries are made (source, window, counts); paper defaults if None.
        max_train_samples, max_val_samples: keep only N keyframes, spread evenly over the
            split's scenes (quick runs).
        dataset_name: provenance written into each sample.
        on_bad_sample: ``raise`` (default) stops at a missing/corrupt image, lidar or
            pseudo-label file with an error naming it; ``skip`` logs a warning, counts it
            (``data/bad_samples``) and, in training, replaces such a sample by the next readable
            one; validation, test and predict leave it out instead (never evaluated twice) and
            report its token (``bad_tokens`` in ``test_metrics.json`` / ``predict_report.json``).
        max_bad_samples: with ``skip``, raise once more samples than this were replaced.
        **loader: see :class:`QueryOccDataModule`.
    """

    def __init__(
        self,
        dataroot: str,
        version: str = "v1.0-trainval",
        train_split: str = "train",
        val_split: str = "val",
        test_split: str | None = None,
        pseudolabel_root: str | None = None,
        occ3d_root: str | None = None,
        image_size: tuple[int, int] = (224, 704),
        supervision: SupervisionConfig | None = None,
        max_train_samples: int | None = None,
        max_val_samples: int | None = None,
        dataset_name: str = "nuscenes",
        on_bad_sample: Literal["raise", "skip"] = "raise",
        max_bad_samples: int = 100,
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
        self.dataroot = Path(dataroot)
        self.version = version
        self.train_split = train_split
        self.val_split = val_split
        self.test_split = test_split or val_split
        self.pseudolabel_root = pseudolabel_root
        self.occ3d_root = occ3d_root
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.supervision = supervision if supervision is not None else SupervisionConfig()
        self.max_train_samples = max_train_samples
        self.max_val_samples = max_val_samples
        self.dataset_name = dataset_name
        self.on_bad_sample = on_bad_sample
        self.max_bad_samples = max_bad_samples
        self._nusc = None

    def _index(self, split: str) -> NuScenesIndex:
        if self._nusc is None:
            self._nusc = load_nuscenes(self.dataroot, self.version)
        index = build_nuscenes_index(self._nusc, split_scenes(self.dataroot, split))
        if not index.keyframes:
            raise ValueError(
                f"split {split!r} of {self.dataroot} ({self.version}) has no keyframes"
            )
        return index

    def _dataset(
        self, split: str, limit: int | None, with_eval: bool, substitute: bool = True
    ) -> NuScenesDataset:
        config = NuScenesSampleConfig(
            image_hw=self.image_size,
            supervision=self.supervision,
            with_eval_targets=with_eval,
            occ3d_root=self.occ3d_root,
            pseudolabel_root=pseudolabel_cache_root(
                self.pseudolabel_root, self.dataroot, self.supervision
            ),
            seed=self.seed,
            on_bad_sample=self.on_bad_sample,
            max_bad_samples=self.max_bad_samples,
            substitute_bad_samples=substitute,
        )
        index = self._index(split)
        # a limit keeps the whole scenes indexed (temporal neighbours, RayIoU origins) and only
        # restricts which keyframes are items
        items = spread_items(len(index.keyframes), limit)
        return NuScenesDataset(index, config, dataset_name=self.dataset_name, items=items)

    def _split_dataset(self, role: str) -> NuScenesDataset:
        split = {"train": self.train_split, "val": self.val_split}.get(role, self.test_split)
        limit = self.max_train_samples if role == "train" else self.max_val_samples
        # only training substitutes unreadable samples: evaluation leaves them out
        return self._dataset(
            split, limit, with_eval=role in ("val", "test"), substitute=role == "train"
        )

    def setup(self, stage: str | None = None) -> None:
        super().setup(stage)
        self._nusc = None  # the index holds what workers need; free the devkit tables
