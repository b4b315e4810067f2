"""The base of every QueryOcc datamodule: loaders, collation and the epoch-carrying sampler.

Subclasses build their ``Dataset``s in :meth:`setup` (never in ``__init__``: Lightning may build
the datamodule on every rank before the data is reachable): the base's :meth:`setup` asks
:meth:`_split_dataset` for the sets a stage needs and sets ``train_set``, ``val_set``,
``test_set`` and ``predict_set``; a datamodule with another structure overrides :meth:`setup`.
Before any set is built, :meth:`check_model_strides` refuses an ``image_size`` or a
``supervision.depth_stride`` that does not fit the attached model's encoder (the check the CLI
runs on the parsed config, for Python-API runs: ``trainer.fit(model, datamodule=dm)``).

Under DDP every loader shards through :class:`~queryocc_pl.data.sampling.EpochIndexSampler`
(rank and world size from the trainer): training shares are padded to equal lengths, evaluation
shares partition the set exactly, so metrics equal a single-process run. The training loader is
a :class:`~queryocc_pl.data.sampling.ResumableDataLoader`, so a checkpoint stores the sampler's
position and ``fit --ckpt_path last`` continues mid-epoch with the same batches.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from queryocc_pl.data.batch import collate_samples
from queryocc_pl.data.sampling import EpochIndexSampler, ResumableDataLoader, ResumableSampler
from queryocc_pl.errors import ConfigError
from queryocc_pl.geometry.strides import check_feature_stride
from queryocc_pl.supervision.config import SupervisionConfig

# the sets each Lightning stage needs (``None``: every set)
STAGE_SETS: dict[str | None, tuple[str, ...]] = {
    None: ("train", "val", "test", "predict"),
    "fit": ("train", "val"),
    "validate": ("val",),
    "test": ("test",),
    "predict": ("predict",),
}


def spread_items(n_keyframes: int, limit: int | None) -> list[int] | None:
    """``limit`` keyframe indices spread evenly over ``range(n_keyframes)`` (``None``: all).

    A quick run's ``max_*_samples`` keyframes then come from every scene of the split instead of
    the first scene only (keyframes are indexed scene by scene).
    """
    if limit is None:
        return None
    if limit < 1:
        raise ConfigError(
            f"data.init_args.max_train_samples / max_val_samples must be >= 1 or null, got {limit}"
        )
    if limit >= n_keyframes:
        return list(range(n_keyframes))
    return [i * n_keyframes // limit for i in range(limit)]


def pseudolabel_cache_root(
    pseudolabel_root: str | None, dataset_root: Path, supervision: SupervisionConfig
) -> str | None:
    """The pseudo-label cache a dataset opens, or None.

    An explicit ``pseudolabel_root`` is always opened (a wrong one then fails at set-up with its
    missing manifest); the default ``<dataset_root>/pseudolabels`` when it exists or when the
    supervision needs pseudo-labels (it then fails there, naming the folder).
    """
    if pseudolabel_root is not None:
        return pseudolabel_root
    default = dataset_root / "pseudolabels"
    return str(default) if default.is_dir() or supervision.uses_pseudo else None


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
            raise ConfigError(
                "data.init_args.batch_size and eval_batch_size must be >= 1 and num_workers >= 0, "
                f"got {batch_size}, {eval_batch_size} and {num_workers}"
            )
        self.batch_size, self.eval_batch_size = batch_size, eval_batch_size
        self.num_workers = num_workers
        self.persistent_workers = persistent_workers
        self.pin_memory = pin_memory
        self.seed = seed
        self.train_set: Dataset[Any] | None = None
        self.val_set: Dataset[Any] | None = None
        self.test_set: Dataset[Any] | None = None
        self.predict_set: Dataset[Any] | None = None

    def setup(self, stage: str | None = None) -> None:
        """Build the sets ``stage`` needs (:data:`STAGE_SETS`) with :meth:`_split_dataset`, after
        :meth:`check_model_strides`."""
        if stage not in STAGE_SETS:
            raise ValueError(
                f"{type(self).__name__}.setup: unknown stage {stage!r}, expected one of "
                f"{sorted(s for s in STAGE_SETS if s)} or None"
            )
        self.check_model_strides()
        for role in STAGE_SETS[stage]:
            setattr(self, f"{role}_set", self._split_dataset(role))

    def check_model_strides(self) -> None:
        """Raise :class:`~queryocc_pl.errors.ConfigError` (naming both keys) when this
        datamodule's ``image_size`` or ``supervision.depth_stride`` (each child's, for a mixture
        with ``datasets``) does not fit the attached LightningModule's
        ``network.encoder.feature_stride``
        (:func:`~queryocc_pl.geometry.strides.check_feature_stride`). Nothing is checked without
        a trainer or without a model that has a ``network_config``."""
        trainer = getattr(self, "trainer", None)
        model = getattr(trainer, "lightning_module", None) if trainer is not None else None
        encoder = getattr(getattr(model, "network_config", None), "encoder", None)
        feature_stride = getattr(encoder, "feature_stride", None)
        if not isinstance(feature_stride, int):
            return
        blocks: list[tuple[str, object]] = [("data", self)]
        children = getattr(self, "datasets", None)
        if isinstance(children, list):
            blocks += [(f"data.datasets[{i}]", child) for i, child in enumerate(children)]
        for where, block in blocks:
            supervision = getattr(block, "supervision", None)
            check_feature_stride(
                feature_stride,
                getattr(block, "image_size", None),
                supervision.depth_stride if isinstance(supervision, SupervisionConfig) else None,
                "model.network.encoder.feature_stride",
                where,
            )

    def build_dataset(self, role: str) -> Dataset[Any]:
        """The dataset of one role alone (``train``, ``val``, ``test``, ``predict``), without
        setting up the others (``queryocc-bench data`` times the training set this way)."""
        return self._split_dataset(role)

    def _split_dataset(self, role: str) -> Dataset[Any]:
        """The dataset of ``role`` (``train``, ``val``, ``test`` or ``predict``)."""
        raise NotImplementedError(
            f"{type(self).__name__} must implement _split_dataset(role) or override setup()"
        )

    def _rank_and_world_size(self) -> tuple[int, int]:
        """This process's rank and the world size: the trainer's, else torch.distributed's."""
        trainer = getattr(self, "trainer", None)
        if trainer is not None:
            return int(trainer.global_rank), int(trainer.world_size)
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            return torch.distributed.get_rank(), torch.distributed.get_world_size()
        return 0, 1

    def _train_batches_done(self) -> int:
        """Batches of the current epoch the trainer has trained on (0 without a trainer)."""
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            return 0
        return int(trainer.fit_loop.epoch_loop.batch_progress.current.processed)

    def _loader(self, dataset: Dataset[Any] | None, stage: str, shuffle: bool) -> DataLoader[Any]:
        if dataset is None:
            raise RuntimeError(
                f"{type(self).__name__}: no {stage} set; was setup() called for this stage?"
            )
        rank, world_size = self._rank_and_world_size()
        train = stage == "train"
        if not train and len(dataset) < world_size:  # type: ignore[arg-type]
            # a rank without a batch would skip the loop and leave the others waiting in the
            # metrics' all-gather: fail on every rank alike instead of hanging
            raise ConfigError(
                f"{type(self).__name__}: the {stage} set has {len(dataset)} sample(s) for "  # type: ignore[arg-type]
                f"{world_size} processes; every rank needs at least one under DDP: evaluate "
                "more samples (e.g. data.init_args.max_val_samples) or on fewer devices"
            )
        sampler = EpochIndexSampler(
            len(dataset),  # type: ignore[arg-type]
            shuffle=shuffle,
            seed=self.seed,
            rank=rank,
            world_size=world_size,
            pad=train,
        )
        return self._loader_with(dataset, sampler, train)

    def _loader_with(
        self, dataset: Dataset[Any], sampler: ResumableSampler, train: bool
    ) -> DataLoader[Any]:
        """The loader of ``dataset`` drawn by ``sampler``; resumable when ``train``."""
        workers = self.num_workers
        kwargs: dict[str, Any] = {
            "batch_size": self.batch_size if train else self.eval_batch_size,
            "sampler": sampler,
            "num_workers": workers,
            "persistent_workers": self.persistent_workers and workers > 0,
            "pin_memory": self.pin_memory,
            "collate_fn": collate_samples,
            "drop_last": train,
        }
        if train:
            return ResumableDataLoader(dataset, batches_done=self._train_batches_done, **kwargs)
        return DataLoader(dataset, **kwargs)

    def train_dataloader(self) -> DataLoader[Any]:
        return self._loader(self.train_set, "train", shuffle=True)

    def val_dataloader(self) -> DataLoader[Any]:
        return self._loader(self.val_set, "val", shuffle=False)

    def test_dataloader(self) -> DataLoader[Any]:
        return self._loader(self.test_set, "test", shuffle=False)

    def predict_dataloader(self) -> DataLoader[Any]:
        return self._loader(self.predict_set, "predict", shuffle=False)
