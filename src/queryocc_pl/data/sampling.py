"""Samplers that carry the epoch to the dataset, shard over ranks, and resume mid-epoch.

Query generation is random. Seeding it from ``(seed, epoch, index)`` — rather than from worker
RNG state — makes a sample identical whichever worker builds it, across restarts and resumes.
The sampler yields ``(index, epoch)`` pairs; datasets accept either form.

Distributed data parallel: :class:`EpochIndexSampler` is a ``DistributedSampler`` subclass that
shards by itself, so Lightning keeps it as it is (Lightning wraps any other sampler in a
``DistributedSamplerWrapper``, which would shuffle a second time and pad evaluation sets with
repeated samples). Training shares are padded by wrapping around to equal lengths (every rank
must take the same number of optimiser steps); evaluation shares are *not* padded
(``pad=False``), so each sample is evaluated exactly once and sum-reduced metrics equal a
single-process run.

Resume: :class:`ResumableDataLoader` exposes ``state_dict`` / ``load_state_dict`` (Lightning
stores them in the checkpoint for "stateful" loaders). The state is the epoch and the number of
samples of that epoch this rank already trained on; on resume the sampler skips them once, so
``fit --ckpt_path last`` sees exactly the batches an uninterrupted run would have seen. Any
sampler whose epoch is a pure function of ``(seed, epoch)`` can resume this way by deriving from
:class:`ResumableSampler` (:class:`EpochIndexSampler` here, the mixture's ``WeightedMixSampler``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import torch
from torch.utils.data import DataLoader, DistributedSampler


class ResumableSampler:
    """The resume skip of an epoch sampler whose order is a pure function of ``(seed, epoch)``.

    Subclasses set ``seed``, ``epoch`` and ``num_samples`` (this rank's share) and drop the first
    :meth:`_take_skip` items of the share they iterate.
    """

    seed: int
    epoch: int
    num_samples: int
    _skip: int = 0  # samples of epoch ``_skip_epoch`` to skip once (resume)
    _skip_epoch: int = -1

    def _take_skip(self) -> int:
        """How many items of this pass to skip; the skip is used up by the call."""
        # the skip belongs to the saved epoch only: a checkpoint written at an epoch's last
        # batch resumes at the next epoch, which Lightning announces through set_epoch
        skip = self._skip if self.epoch == self._skip_epoch else 0
        self._skip, self._skip_epoch = 0, -1
        return skip

    def state_dict(self, consumed: int) -> dict[str, int]:
        """The resume state after this rank trained on ``consumed`` samples of the epoch."""
        return {"epoch": self.epoch, "consumed": int(consumed), "seed": self.seed}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Skip the ``consumed`` samples of ``epoch`` in the next pass (once)."""
        for key in ("epoch", "consumed"):
            if key not in state:
                raise ValueError(f"sampler state: key {key!r} missing, got keys {sorted(state)}")
        if int(state.get("seed", self.seed)) != self.seed:
            raise ValueError(
                f"sampler state: saved with seed {state['seed']} but the datamodule has seed "
                f"{self.seed}; resume with the same data.seed"
            )
        self.epoch = self._skip_epoch = int(state["epoch"])
        self._skip = min(max(int(state["consumed"]), 0), self.num_samples)


class EpochIndexSampler(ResumableSampler, DistributedSampler):
    """Yields ``(index, epoch)`` of this rank's share; shuffles per epoch when asked.

    The global order of an epoch is a seeded permutation of ``range(num_samples)`` (or the
    identity); rank ``r`` of ``world_size`` takes ``order[r::world_size]``.

    Args:
        num_samples: dataset length (all ranks together).
        shuffle: permute per epoch (seeded by ``seed`` and the epoch).
        seed: seeds the permutation.
        rank, world_size: this process's share.
        pad: wrap around so that every rank gets ``ceil(num_samples / world_size)`` items
            (training); without it the shares partition the dataset exactly (evaluation).

    Lightning calls :meth:`set_epoch` at each epoch start.
    """

    def __init__(
        self,
        num_samples: int,
        shuffle: bool = True,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        pad: bool = True,
    ) -> None:
        if num_samples < 0:
            raise ValueError(f"num_samples must be >= 0, got {num_samples}")
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"EpochIndexSampler: rank {rank} of world size {world_size}")
        # Not DistributedSampler.__init__: it needs a dataset and an initialised process group.
        self.dataset_size = num_samples
        self.shuffle = shuffle
        self.seed = seed
        self.rank, self.num_replicas = rank, world_size
        self.pad = pad
        self.drop_last = False
        self.epoch = 0
        if pad:
            self.num_samples = -(-num_samples // world_size)
        else:
            self.num_samples = len(range(rank, num_samples, world_size))
        self.total_size = self.num_samples * world_size if pad else num_samples

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        # The full share even while a resume skip is pending: Lightning counts the batches of
        # the resumed epoch from the restored progress, so the epoch still ends where it would.
        return self.num_samples

    def global_order(self) -> list[int]:
        """The epoch's order over all ranks (before sharding), ``dataset_size`` long."""
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
            return torch.randperm(self.dataset_size, generator=g).tolist()
        return list(range(self.dataset_size))

    def indices(self) -> list[int]:
        """This rank's indices of the epoch (before any resume skip)."""
        order = self.global_order()
        if self.pad and order and len(order) < self.total_size:
            repeats = -(-self.total_size // len(order))
            order = (order * repeats)[: self.total_size]
        return order[self.rank :: self.num_replicas]

    def __iter__(self) -> Iterator[tuple[int, int]]:  # type: ignore[override]
        share = self.indices()[self._take_skip() :]
        epoch = self.epoch
        return iter([(i, epoch) for i in share])


class ResumableDataLoader(DataLoader):
    """A ``DataLoader`` whose sampler position is saved in checkpoints.

    Args:
        *args, **kwargs: as ``DataLoader``; ``sampler`` must be a :class:`ResumableSampler`
            (:class:`EpochIndexSampler`, ``WeightedMixSampler``).
        batches_done: returns how many batches of the current epoch the training loop has
            finished (the datamodule reads it from the trainer). Counting batches handed out by
            the iterator instead would be off by the loop's and the workers' prefetch.
    """

    def __init__(
        self, *args: Any, batches_done: Callable[[], int] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        if not isinstance(self.sampler, ResumableSampler):
            raise ValueError(
                f"ResumableDataLoader: sampler must be an EpochIndexSampler or another "
                f"ResumableSampler, got {type(self.sampler).__name__}"
            )
        self._batches_done = batches_done

    def state_dict(self) -> dict[str, int]:
        done = self._batches_done() if self._batches_done is not None else 0
        sampler: ResumableSampler = self.sampler  # type: ignore[assignment]
        return sampler.state_dict(consumed=done * int(self.batch_size or 1))

    def load_state_dict(self, state: dict[str, Any]) -> None:
        sampler: ResumableSampler = self.sampler  # type: ignore[assignment]
        sampler.load_state_dict(state)


def unpack_index(item: int | tuple[int, int]) -> tuple[int, int]:
    """``(index, epoch)`` from a plain index (epoch 0) or a sampler pair."""
    if isinstance(item, tuple):
        return int(item[0]), int(item[1])
    return int(item), 0
