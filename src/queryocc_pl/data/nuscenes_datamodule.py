"""``NuScenesDataModule``: real nuScenes (trainval, mini) and simtown through the devkit.

Splits are scene lists: for real nuScenes the devkit's official splits (``train``, ``val``,
``mini_train``, ``mini_val``, ...); for a dataroot that ships a ``splits.json`` (simtown writes
one) the names in that file take precedence.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from queryocc_pl.data.keyframe_datamodule import KeyframeDataModule, stage_table
from queryocc_pl.data.nuscenes_dataset import NuScenesDataset, NuScenesSampleConfig
from queryocc_pl.data.nuscenes_index import NuScenesIndex, build_nuscenes_index, load_nuscenes
from queryocc_pl.formats.nuscenes_splits import split_scenes

log = logging.getLogger(__name__)


class NuScenesDataModule(KeyframeDataModule):
    """nuScenes-format data: keyframes, their temporal window, pseudo-labels and/or lidar.

    Args:
        dataroot: folder holding ``<version>/`` tables, ``samples/``, ``sweeps/``.
        version: ``v1.0-trainval``, ``v1.0-mini``, ``v1.0-simtown``...
        train_split, val_split, test_split: split names (see :func:`~queryocc_pl.formats.nuscenes_splits.split_scenes`).
        occ3d_root: Occ3D ``gts`` folder (default ``<dataroot>/gts``).
        lidarseg: also evaluate lidar segmentation (supplement "Lidar segmentation"): validation,
            test and predict samples carry the keyframe's lidar points with their
            nuScenes-lidarseg labels and pseudo-label ids; the module scores both
            (``{stage}/lidarseg/*``, ``{stage}/lidarseg_pseudo/*``, ``test_metrics.json``'s
            ``lidarseg``) and predict writes per-point ids for ``queryocc-eval lidarseg``. Needs
            nuScenes-lidarseg in the dataroot (simtown writes it).
        dataset_name: provenance written into each sample.
        **kwargs: the shared arguments (image size, supervision — paper defaults if None —,
            pseudo-label cache, limits, ``on_bad_sample``, loader): see
            :class:`~queryocc_pl.data.keyframe_datamodule.KeyframeDataModule`.
    """

    def __init__(
        self,
        dataroot: str,
        version: str = "v1.0-trainval",
        train_split: str = "train",
        val_split: str = "val",
        test_split: str | None = None,
        occ3d_root: str | None = None,
        lidarseg: bool = False,
        dataset_name: str = "nuscenes",
        **kwargs: Any,
    ) -> None:
        super().__init__(dataset_name=dataset_name, **kwargs)
        self.dataroot = Path(dataroot)
        self.version = version
        self.splits = stage_table(train_split, val_split, test_split, test_split is not None)
        self.occ3d_root = occ3d_root
        self.lidarseg = lidarseg
        self._nusc = None

    dataset_class = NuScenesDataset

    def _index(self, stage: str) -> NuScenesIndex:
        if self._nusc is None:
            self._nusc = load_nuscenes(self.dataroot, self.version)
        split = self.splits[stage]
        index = build_nuscenes_index(self._nusc, split_scenes(self.dataroot, split))
        if not index.keyframes:
            raise ValueError(
                f"split {split!r} of {self.dataroot} ({self.version}) has no keyframes"
            )
        if self.lidarseg and stage != "train" and index.lidarseg_train_ids is None:
            raise ValueError(
                f"data.init_args.lidarseg=true but {self.dataroot} ({self.version}) has no "
                f"nuScenes-lidarseg: expected {self.dataroot / self.version / 'lidarseg.json'} "
                "(with the lidarseg category.json) and lidarseg/<version>/*_lidarseg.bin"
            )
        return index

    def _sample_config(self, role: str) -> NuScenesSampleConfig:
        return NuScenesSampleConfig(
            **self._sample_options(self.dataroot, role),
            with_eval_targets=role in ("val", "test"),
            occ3d_root=self.occ3d_root,
            with_lidarseg=self.lidarseg and role in ("val", "test", "predict"),
        )

    def setup(self, stage: str | None = None) -> None:
        super().setup(stage)
        self._nusc = None  # the index holds what workers need; free the devkit tables
