"""A seeded, weighted, rank-aware sampler over concatenated datasets, and their concatenation.

Each epoch draws one *global* stream of ``num_samples`` positions: the dataset of every position
by weight (``torch.multinomial`` with replacement), then the item within that dataset by walking
a seeded permutation of it (reshuffled whenever it is used up), so items are uniform within a
dataset and repeat only once all of its items were drawn. Rank ``r`` of ``world_size`` takes
``stream[r::world_size]``: the ranks' streams partition the global stream, so together they keep
the weights exactly as one process would, and no position is seen twice.

The stream is a pure function of ``(seed, epoch)``; Lightning calls :meth:`set_epoch` each epoch.
As a :class:`~queryocc_pl.data.sampling.ResumableSampler` it resumes mid-epoch in a
``ResumableDataLoader``: the rank's share of the saved epoch is skipped up to its position.
The sampler subclasses ``DistributedSampler`` only so that Lightning does not wrap it in a second
distributed sampler (it replaces any sampler that is not one): the sharding is done here.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator, Sequence
from typing import Any

import torch
from torch.utils.data import Dataset, DistributedSampler

from queryocc_pl.data.sampling import ResumableSampler, unpack_index


class MixedDataset(Dataset[Any]):
    """Datasets side by side: global index ``offsets[d] + i`` is item ``i`` of dataset ``d``.

    Unlike ``torch.utils.data.ConcatDataset`` it forwards ``(index, epoch)`` pairs, so every child
    still seeds its query draws from the epoch.
    """

    def __init__(self, datasets: Sequence[Dataset[Any]]) -> None:
        if not datasets:
            raise ValueError("MixedDataset: no datasets")
        self.datasets = list(datasets)
        self.sizes = [len(d) for d in self.datasets]  # type: ignore[arg-type]
        empty = [i for i, n in enumerate(self.sizes) if n == 0]
        if empty:
            raise ValueError(f"MixedDataset: dataset(s) {empty} are empty")
        self.offsets = [0]
        for n in self.sizes:
            self.offsets.append(self.offsets[-1] + n)

    def __len__(self) -> int:
        return self.offsets[-1]

    def locate(self, index: int) -> tuple[int, int]:
        """``(dataset, item)`` of a global index."""
        if not 0 <= index < len(self):
            raise IndexError(f"MixedDataset index {index} outside [0, {len(self)})")
        d = bisect.bisect_right(self.offsets, index) - 1
        return d, index - self.offsets[d]

    def __getitem__(self, item: int | tuple[int, int]) -> Any:
        index, epoch = unpack_index(item)
        d, local = self.locate(index)
        return self.datasets[d][(local, epoch)]


class WeightedMixSampler(ResumableSampler, DistributedSampler):
    """Yields ``(global index, epoch)`` of a :class:`MixedDataset`, by dataset weight, per rank.

    Args:
        sizes: items per dataset (``MixedDataset.sizes``).
        weights: sampling weight per dataset (>= 0, not all 0; normalised here).
        num_samples: length of the global stream per epoch (all ranks together); rounded up to
            a multiple of ``world_size`` so that every rank gets the same number of steps.
        seed: seeds the stream with the epoch.
        rank, world_size: this process's share.
    """

    def __init__(
        self,
        sizes: Sequence[int],
        weights: Sequence[float],
        num_samples: int,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if len(sizes) != len(weights) or not sizes:
            raise ValueError(
                f"WeightedMixSampler: {len(sizes)} dataset size(s) but {len(weights)} weight(s)"
            )
        if any(n < 1 for n in sizes):
            raise ValueError(f"WeightedMixSampler: every dataset needs items, sizes {list(sizes)}")
        w = torch.tensor([float(x) for x in weights], dtype=torch.float64)
        if not torch.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise ValueError(
                f"WeightedMixSampler: weights must be finite, >= 0 and not all 0, got {list(weights)}"
            )
        if num_samples < 1:
            raise ValueError(f"WeightedMixSampler: num_samples must be >= 1, got {num_samples}")
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"WeightedMixSampler: rank {rank} of world size {world_size}")
        # Not DistributedSampler.__init__: it needs a dataset and an initialised process group.
        self.sizes = [int(n) for n in sizes]
        self.probabilities = w / w.sum()
        self.num_replicas = world_size
        self.rank = rank
        self.seed = seed
        self.epoch = 0
        self.shuffle = True
        self.drop_last = False
        self.num_samples = -(-num_samples // world_size)  # per rank
        self.total_size = self.num_samples * world_size

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.num_samples

    def global_stream(self) -> list[int]:
        """The epoch's global index stream (all ranks), ``total_size`` long."""
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        datasets = torch.multinomial(
            self.probabilities, self.total_size, replacement=True, generator=g
        ).tolist()
        offsets = [0]
        for n in self.sizes:
            offsets.append(offsets[-1] + n)
        orders: list[list[int]] = [[] for _ in self.sizes]
        out = []
        for d in datasets:
            if not orders[d]:  # (re)shuffle dataset d when its permutation is used up
                orders[d] = torch.randperm(self.sizes[d], generator=g).tolist()[::-1]
            out.append(offsets[d] + orders[d].pop())
        return out

    def __iter__(self) -> Iterator[tuple[int, int]]:  # type: ignore[override]
        stream = self.global_stream()[self.rank :: self.num_replicas][self._take_skip() :]
        epoch = self.epoch
        return iter([(i, epoch) for i in stream])
