"""Samplers that carry the epoch to the dataset, so per-sample randomness is reproducible.

Query generation is random. Seeding it from ``(seed, epoch, index)`` — rather than from worker
RNG state — makes a sample identical whichever worker builds it, across restarts and resumes.
The sampler yields ``(index, epoch)`` pairs; datasets accept either form.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


class EpochIndexSampler(Sampler[tuple[int, int]]):
    """Yields ``(index, epoch)``; shuffles per epoch with a seeded permutation when asked.

    Lightning calls :meth:`set_epoch` at each epoch start (and wraps this sampler for DDP).
    """

    def __init__(self, num_samples: int, shuffle: bool = True, seed: int = 0) -> None:
        if num_samples < 0:
            raise ValueError(f"num_samples must be >= 0, got {num_samples}")
        self.num_samples = num_samples
        self.shuffle = shuffle
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self) -> Iterator[tuple[int, int]]:
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
            order = torch.randperm(self.num_samples, generator=g).tolist()
        else:
            order = list(range(self.num_samples))
        epoch = self.epoch
        return iter([(i, epoch) for i in order])


def unpack_index(item: int | tuple[int, int]) -> tuple[int, int]:
    """``(index, epoch)`` from a plain index (epoch 0) or a sampler pair."""
    if isinstance(item, tuple):
        return int(item[0]), int(item[1])
    return int(item), 0
