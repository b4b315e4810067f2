"""``MixedDataModule``: train on several datamodules at once, by weight; evaluate on one.

YAML (LightningCLI / jsonargparse parse ``list[QueryOccDataModule]`` as subclass specs)::

    data:
      class_path: queryocc_pl.data.mixed_datamodule.MixedDataModule
      init_args:
        datasets:
          - class_path: queryocc_pl.data.nuscenes_datamodule.NuScenesDataModule
            init_args: {dataroot: data/nuscenes, image_size: [224, 704]}
          - class_path: queryocc_pl.data.av2_datamodule.AV2DataModule
            init_args: {root: data/av2, image_size: [224, 704]}
        weights: [0.5, 0.5]
        eval_dataset: 0

Training draws each sample's dataset by weight and its item uniformly within that dataset
(:class:`~queryocc_pl.data.mixed_sampler.WeightedMixSampler`), so a batch mixes datasets and
rigs (6/7/8 cameras are padded by ``collate_samples``; every child must use one ``image_size``,
checked at construction). Under DDP every rank takes its own slice of one seeded global stream
(rank and world size from the trainer), so the weights hold over all ranks together; the
training loader is resumable (``fit --ckpt_path last`` continues the stream mid-epoch). Validation,
test and predict use the ``eval_dataset`` child alone (an Occ3D-format, nuScenes-style set).

The loader settings of this module (batch size, workers, ...) apply; the children's own are
ignored. Per-dataset losses and sample counts are logged by the model from ``batch.dataset``.

``configs/demo-mixed.yaml`` uses the subclass ``simtown.datamodule.SimtownMixedDataModule``,
which generates its simtown formats when missing (the generator is a sibling package; this one
never imports it).
"""

from __future__ import annotations

import logging
from typing import Any

from torch.utils.data import DataLoader

from queryocc_pl.data.base_datamodule import QueryOccDataModule
from queryocc_pl.data.mixed_sampler import MixedDataset, WeightedMixSampler
from queryocc_pl.errors import ConfigError

log = logging.getLogger(__name__)


def _describe(dm: QueryOccDataModule, i: int) -> str:
    name = getattr(dm, "dataset_name", None)
    return f"datasets[{i}] ({type(dm).__name__}{f' {name!r}' if name else ''})"


class MixedDataModule(QueryOccDataModule):
    """Weighted mixture of datamodules for training; one of them for evaluation.

    Args:
        datasets: the children (each a :class:`QueryOccDataModule` subclass).
        weights: sampling weight per child (default equal); normalised.
        samples_per_epoch: training samples per epoch over all ranks (default: the sum of the
            children's train set sizes).
        eval_dataset: index of the child used for validation, test and predict.
        **loader: batch sizes, workers, ``pin_memory`` and ``seed`` (which seeds the mixture
            stream; the children's ``seed`` seeds their query draws): see
            :class:`QueryOccDataModule`.

    Raises:
        ValueError: no children, a weight list of another length, negative weights, a bad
            ``eval_dataset``, or children configured to different ``image_size`` (named).
    """

    def __init__(
        self,
        datasets: list[QueryOccDataModule],
        weights: list[float] | None = None,
        samples_per_epoch: int | None = None,
        eval_dataset: int = 0,
        **loader: Any,
    ) -> None:
        super().__init__(**loader)
        if not datasets:
            raise ConfigError("MixedDataModule: 'datasets' is empty; give at least one datamodule")
        for i, dm in enumerate(datasets):
            if not isinstance(dm, QueryOccDataModule):
                raise ConfigError(
                    f"MixedDataModule: datasets[{i}] is a {type(dm).__name__}, expected a "
                    "QueryOccDataModule"
                )
        weights = [1.0] * len(datasets) if weights is None else [float(w) for w in weights]
        if len(weights) != len(datasets):
            raise ConfigError(
                f"MixedDataModule: {len(datasets)} datasets but {len(weights)} weights"
            )
        if any(not w >= 0 for w in weights) or sum(weights) <= 0:
            raise ConfigError(f"MixedDataModule: weights must be >= 0 and not all 0, got {weights}")
        if not 0 <= eval_dataset < len(datasets):
            raise ConfigError(
                f"MixedDataModule: eval_dataset={eval_dataset} but there are {len(datasets)} datasets"
            )
        if samples_per_epoch is not None and samples_per_epoch < 1:
            raise ConfigError(
                f"MixedDataModule: samples_per_epoch must be >= 1, got {samples_per_epoch}"
            )
        sizes = {}
        for i, dm in enumerate(datasets):
            size = getattr(dm, "image_size", None)
            if size is None:
                raise ConfigError(f"MixedDataModule: {_describe(dm, i)} has no 'image_size'")
            sizes[_describe(dm, i)] = (int(size[0]), int(size[1]))
        if len(set(sizes.values())) > 1:
            listing = ", ".join(f"{k}: {list(v)}" for k, v in sizes.items())
            raise ConfigError(
                "MixedDataModule: all datasets must have the same image_size so that their "
                f"samples batch together; got {listing}"
            )
        self.datasets = list(datasets)
        self.weights = weights
        self.samples_per_epoch = samples_per_epoch
        self.eval_dataset = eval_dataset
        self.image_size = next(iter(sizes.values()))

    # ------------------------------------------------------------------ lifecycle
    def prepare_data(self) -> None:
        for dm in self.datasets:
            dm.prepare_data()

    def setup(self, stage: str | None = None) -> None:
        self.check_model_strides()  # each child's image size and depth stride vs the model's
        evaluator = self.datasets[self.eval_dataset]
        if stage in (None, "fit"):
            for dm in self.datasets:
                dm.setup("fit")
            missing = [
                _describe(dm, i) for i, dm in enumerate(self.datasets) if dm.train_set is None
            ]
            if missing:
                raise ConfigError(f"MixedDataModule: no training samples in {missing}")
            self.train_set = MixedDataset([dm.train_set for dm in self.datasets])  # type: ignore[misc]
            self.val_set = evaluator.val_set
        if stage == "validate":
            evaluator.setup("validate")
            self.val_set = evaluator.val_set
        if stage in (None, "test"):
            evaluator.setup("test")
            self.test_set = evaluator.test_set
        if stage in (None, "predict"):
            evaluator.setup("predict")
            self.predict_set = evaluator.predict_set

    # ------------------------------------------------------------------ loaders
    def train_sampler(self) -> WeightedMixSampler:
        """The sampler of :meth:`train_dataloader` (after ``setup("fit")``)."""
        if not isinstance(self.train_set, MixedDataset):
            raise RuntimeError("MixedDataModule: no train set; was setup('fit') called?")
        rank, world_size = self._rank_and_world_size()
        return WeightedMixSampler(
            self.train_set.sizes,
            self.weights,
            num_samples=self.samples_per_epoch or len(self.train_set),
            seed=self.seed,
            rank=rank,
            world_size=world_size,
        )

    def train_dataloader(self) -> DataLoader[Any]:
        sampler = self.train_sampler()
        log.info(
            "MixedDataModule: %s with weights %s, %d samples per epoch on rank %d of %d",
            [_describe(dm, i) for i, dm in enumerate(self.datasets)],
            self.weights,
            sampler.total_size,
            sampler.rank,
            sampler.num_replicas,
        )
        return self._loader_with(self.train_set, sampler, train=True)  # type: ignore[arg-type]
