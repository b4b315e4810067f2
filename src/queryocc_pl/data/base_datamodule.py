"""The base of every QueryOcc datamodule: loaders, collation and the epoch-carrying sampler.

Subclasses build their ``Dataset``s in :meth:`setup` (never in ``__init__``: Lightning may build
the datamodule on every rank before the data is reachable) and set ``train_set``, ``val_set``,
``test_set`` and ``predict_set``.
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from queryocc_pl.data.batch import collate_samples
from queryocc_pl.data.sampling import EpochIndexSampler


class QueryOccDataModule(LightningDataModule):
    """Loader settings shared by all datasets.

    Args:
        batch_size: samples per device and step.
        eval_batch_size: samples per device in validation/test/predict.
        num_workers: loader worker processes (0 = load in the main process).
        persistent_workers: keep workers alive between epochs (with ``num_workers > 0``).
        pin_memory: page-lock batches for faster host-to-GPU copies.
        seed: seeds shuffling and the per-sample query draws.
    """

    def __init__(
        self,
        batch_size: int = 4,
        eval_batch_size: int = 1,
        num_workers: int = 4,
        persistent_workers: bool = True,
        pin_memory: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if batch_size < 1 or eval_batch_size < 1 or num_workers < 0:
            raise ValueError("batch_size and eval_batch_size must be >= 1 and num_workers >= 0")
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self.num_workers = num_workers
        self.persistent_workers = persistent_workers
        self.pin_memory = pin_memory
        self.seed = seed
        self.train_set: Dataset[Any] | None = None
        self.val_set: Dataset[Any] | None = None
        self.test_set: Dataset[Any] | None = None
        self.predict_set: Dataset[Any] | None = None

    def _loader(self, dataset: Dataset[Any] | None, stage: str, shuffle: bool) -> DataLoader[Any]:
        if dataset is None:
            raise RuntimeError(
                f"{type(self).__name__}: no {stage} set; was setup() called for this stage?"
            )
        workers = self.num_workers
        return DataLoader(
            dataset,
            batch_size=self.batch_size if stage == "train" else self.eval_batch_size,
            sampler=EpochIndexSampler(len(dataset), shuffle=shuffle, seed=self.seed),  # type: ignore[arg-type]
            num_workers=workers,
            persistent_workers=self.persistent_workers and workers > 0,
            pin_memory=self.pin_memory,
            collate_fn=collate_samples,
            drop_last=stage == "train",
        )

    def train_dataloader(self) -> DataLoader[Any]:
        return self._loader(self.train_set, "train", shuffle=True)

    def val_dataloader(self) -> DataLoader[Any]:
        return self._loader(self.val_set, "val", shuffle=False)

    def test_dataloader(self) -> DataLoader[Any]:
        return self._loader(self.test_set, "test", shuffle=False)

    def predict_dataloader(self) -> DataLoader[Any]:
        return self._loader(self.predict_set, "predict", shuffle=False)
