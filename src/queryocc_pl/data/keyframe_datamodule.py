"""The arguments every keyframe datamodule (nuScenes, AV2, nuPlan) shares, and its datasets' roles.

:class:`KeyframeDataModule` holds the input size, the supervision, the pseudo-label cache, the
quick-run limits, the provenance name and the bad-sample policy; the loader settings pass through
to :class:`~queryocc_pl.data.base_datamodule.QueryOccDataModule`. A subclass adds where its files
are and implements :meth:`KeyframeDataModule._dataset`, building its dataset from
:meth:`KeyframeDataModule._sample_options`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from queryocc_pl.data.base_datamodule import (
    QueryOccDataModule,
    pseudolabel_cache_root,
    spread_items,
)
from queryocc_pl.data.keyframe_dataset import KeyframeDataset, SampleConfig
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.depth_rays import EVAL_DEPTH_RAYS


class KeyframeDataModule(QueryOccDataModule):
    """Arguments shared by the keyframe datamodules.

    Args:
        image_size: network input ``[H, W]``.
        supervision: how queries are made (the subclass gives its default).
        pseudolabel_root: pseudo-label cache (default ``<dataset root>/pseudolabels`` when it
            exists); one the supervision reads must hold its ``manifest.json`` (else set-up fails).
        max_train_samples, max_val_samples: keep only N keyframes, spread evenly over the
            split's scenes (quick runs).
        dataset_name: provenance written into each sample.
        on_bad_sample: ``raise`` (default) stops at a missing/corrupt image, lidar or
            pseudo-label file with an error naming it; ``skip`` logs a warning, counts it
            (``data/bad_samples``) and, in training, replaces such a sample by the next readable
            one; validation, test and predict leave it out instead (never evaluated twice) and
            report its token (``bad_tokens`` in ``test_metrics.json`` / ``predict_report.json``).
        max_bad_samples: with ``skip``, raise once more samples than this were unreadable.
        **loader: batch sizes, workers, ``pin_memory``, ``seed``: see :class:`QueryOccDataModule`.
    """

    def __init__(
        self,
        image_size: tuple[int, int] = (224, 704),
        supervision: SupervisionConfig | None = None,
        pseudolabel_root: str | None = None,
        max_train_samples: int | None = None,
        max_val_samples: int | None = None,
        dataset_name: str = "keyframes",
        on_bad_sample: Literal["raise", "skip"] = "raise",
        max_bad_samples: int = 100,
        **loader: Any,
    ) -> None:
        super().__init__(**loader)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.supervision = supervision if supervision is not None else SupervisionConfig()
        self.pseudolabel_root = pseudolabel_root
        self.max_train_samples, self.max_val_samples = max_train_samples, max_val_samples
        self.dataset_name = dataset_name
        self.on_bad_sample, self.max_bad_samples = on_bad_sample, max_bad_samples

    #: the dataset class the subclass serves
    dataset_class: type[KeyframeDataset] = KeyframeDataset

    def _split_dataset(self, role: str) -> KeyframeDataset:
        """The dataset of ``role`` (``train``, ``val``, ``test``; ``predict`` reads the test
        stage): the stage's whole index (temporal neighbours and RayIoU origins come from every
        scene), its items limited by ``max_*_samples``."""
        limit = self.max_train_samples if role == "train" else self.max_val_samples
        index = self._index("test" if role == "predict" else role)
        items = spread_items(len(index.keyframes), limit)
        config = self._sample_config(role)
        return self.dataset_class(index, config, dataset_name=self.dataset_name, items=items)

    def _index(self, stage: str) -> Any:
        """The keyframe index of ``stage`` (``train``, ``val``, ``test``)."""
        raise NotImplementedError

    def keyframe_index(self, stage: str) -> Any:
        """The whole keyframe index of ``stage`` (``train``, ``val``, ``test``), as its datasets
        read it: every keyframe and camera (``queryocc-prep`` labels exactly these images)."""
        return self._index(stage)

    def _sample_config(self, role: str) -> SampleConfig:
        """The dataset's sample options for ``role`` (from :meth:`_sample_options`)."""
        raise NotImplementedError

    def _sample_options(self, dataset_root: Path, role: str) -> dict[str, Any]:
        """The :class:`~queryocc_pl.data.keyframe_dataset.SampleConfig` fields of ``role``:
        only training substitutes unreadable samples (evaluation leaves them out); validation
        and test carry the depth figures' rays."""
        return {
            "image_hw": self.image_size,
            "supervision": self.supervision,
            "pseudolabel_root": pseudolabel_cache_root(
                self.pseudolabel_root, dataset_root, self.supervision
            ),
            "seed": self.seed,
            "on_bad_sample": self.on_bad_sample,
            "max_bad_samples": self.max_bad_samples,
            "substitute_bad_samples": role == "train",
            "depth_rays": EVAL_DEPTH_RAYS if role in ("val", "test") else 0,
        }


def stage_table(train: Any, val: Any, test: Any, test_given: bool) -> dict[str, Any]:
    """``{"train", "val", "test"}`` -> value, the test value falling back to the validation one
    when no test split is given."""
    return {"train": train, "val": val, "test": test if test_given else val}
