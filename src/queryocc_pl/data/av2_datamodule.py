"""``AV2DataModule``: the Argoverse 2 Sensor dataset through the ``av2`` API.

Splits are the release's folders (``train/``, ``val/``, ``test/`` of log ids), optionally narrowed
by a log allow-list (a list of ids, or a text/YAML file of them, see
:func:`~queryocc_pl.data.nuplan_db.read_log_list`). AV2 has no Occ3D ground truth, so every split
serves training-style samples (lidar supervision by default, semantics/VFM where the pseudo-label
cache has them); the model's loss masks the terms whose targets are absent.
"""

from __future__ import annotations

from typing import Any

from queryocc_pl.data.av2_dataset import AV2Dataset, AV2SampleConfig
from queryocc_pl.data.av2_index import AV2_RING_CAMERAS, AV2Index, build_av2_index
from queryocc_pl.data.keyframe_datamodule import stage_table
from queryocc_pl.data.log_datamodule import LogDataModule


class AV2DataModule(LogDataModule):
    """Argoverse 2 Sensor keyframes with their temporal window, lidar and/or pseudo-labels.

    Args:
        root: folder holding the split folders ``train/``, ``val/``, ``test/``.
        horizon_fraction: where the principal-point row lands in the crop (see ``av2_dataset``).
        train_split, val_split, test_split: split folder names (test defaults to val).
        dataset_name: provenance written into each sample.
        **kwargs: log allow-lists (``train_logs`` ...), ``keyframe_hz`` (10 Hz sweeps
            subsampled), supervision (default lidar): see :class:`LogDataModule`; image size,
            pseudo-label cache, limits, bad samples, loader: see :class:`KeyframeDataModule`.
    """

    def __init__(
        self,
        root: str,
        horizon_fraction: float = 0.3,
        train_split: str = "train",
        val_split: str = "val",
        test_split: str | None = None,
        dataset_name: str = "av2",
        **kwargs: Any,
    ) -> None:
        given = test_split is not None
        super().__init__(root, test_split_given=given, dataset_name=dataset_name, **kwargs)
        self.splits = stage_table(train_split, val_split, test_split, given)
        self.horizon_fraction = horizon_fraction

    dataset_class = AV2Dataset

    def _index(self, stage: str) -> AV2Index:
        split, logs = self.splits[stage], self._allowed_logs(stage)
        index = build_av2_index(self.root, split, logs, self.keyframe_hz, AV2_RING_CAMERAS)
        if not index.keyframes:
            raise ValueError(
                f"AV2 split {self.splits[stage]!r} of {self.root} has no keyframe with all ring cameras"
            )
        return index

    def _sample_config(self, role: str) -> AV2SampleConfig:
        options = self._sample_options(self.root, role)
        return AV2SampleConfig(**options, horizon_fraction=self.horizon_fraction)
