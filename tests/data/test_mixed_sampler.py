"""WeightedMixSampler and MixedDataset: weights, per-dataset uniformity, rank sharding, epochs."""

from __future__ import annotations

from collections import Counter

import pytest
from torch.utils.data import Dataset, DistributedSampler

from queryocc_pl.data.mixed_sampler import MixedDataset, WeightedMixSampler

SIZES = (4000, 3000, 2000)
WEIGHTS = (0.5, 0.3, 0.2)


def _make_sampler(rank: int = 0, world_size: int = 1, n: int = 3000, **kw) -> WeightedMixSampler:
    return WeightedMixSampler(
        kw.pop("sizes", SIZES), kw.pop("weights", WEIGHTS), n, seed=7, rank=rank,
        world_size=world_size, **kw,
    )  # fmt: skip


def _dataset_of(index: int, sizes: tuple[int, ...] = SIZES) -> int:
    bound = 0
    for d, n in enumerate(sizes):
        bound += n
        if index < bound:
            return d
    raise AssertionError(index)


class _Items(Dataset):
    """A dataset that returns what it was asked for, tagged with its name."""

    def __init__(self, name: str, n: int) -> None:
        self.name, self.n = name, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, item: tuple[int, int]) -> tuple[str, int, int]:
        return (self.name, *item)


def test_two_ranks_partition_the_global_stream_and_keep_the_weights() -> None:
    ranks = [_make_sampler(rank=r, world_size=2) for r in (0, 1)]
    streams = [[i for i, _ in s] for s in ranks]
    assert [len(s) for s in streams] == [1500, 1500]
    assert [len(s) for s in ranks] == [1500, 1500]
    # disjoint: no item is drawn twice while each dataset has unused items
    assert not set(streams[0]) & set(streams[1])
    # the union is the one-process stream, interleaved
    merged = [None] * 3000
    merged[0::2], merged[1::2] = streams[0], streams[1]
    assert merged == [i for i, _ in _make_sampler()]
    counts = Counter(_dataset_of(i) for i in streams[0] + streams[1])
    for d, w in enumerate(WEIGHTS):
        assert abs(counts[d] / 3000 - w) < 0.03, (d, counts)  # 3 sigma is 0.027 for w = 0.5
    # every rank alone keeps the weights too (it is a thinned copy of the same stream)
    rank1 = Counter(_dataset_of(i) for i in streams[1])
    assert abs(rank1[0] / 1500 - 0.5) < 0.04


def test_items_are_uniform_within_a_dataset_and_repeat_only_after_a_full_pass() -> None:
    sampler = _make_sampler(n=30, sizes=(3, 1000), weights=(1.0, 0.0))
    stream = [i for i, _ in sampler]
    assert set(stream) == {0, 1, 2}
    for start in range(0, 30, 3):  # each block of 3 draws is a permutation of the 3 items
        assert sorted(stream[start : start + 3]) == [0, 1, 2]
    assert all(epoch == 0 for _, epoch in sampler)


def test_set_epoch_changes_the_stream_deterministically() -> None:
    a, b = _make_sampler(n=200), _make_sampler(n=200)
    first = list(a)
    assert list(b) == first  # same seed and epoch: same stream
    a.set_epoch(1)
    second = list(a)
    assert [i for i, _ in second] != [i for i, _ in first]
    assert {e for _, e in second} == {1}
    b.set_epoch(1)
    assert list(b) == second
    a.set_epoch(0)
    assert list(a) == first


def test_odd_lengths_are_padded_to_equal_shares_and_it_is_a_distributed_sampler() -> None:
    shares = [_make_sampler(rank=r, world_size=3, n=10) for r in range(3)]
    assert [len(list(s)) for s in shares] == [4, 4, 4]
    assert shares[0].total_size == 12
    # Lightning leaves DistributedSampler instances alone instead of wrapping them again
    assert isinstance(shares[0], DistributedSampler)


def test_bad_arguments_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="3 dataset size"):
        WeightedMixSampler(SIZES, (1.0, 1.0), 10)
    with pytest.raises(ValueError, match="weights must be finite"):
        WeightedMixSampler(SIZES, (1.0, -1.0, 1.0), 10)
    with pytest.raises(ValueError, match="not all 0"):
        WeightedMixSampler(SIZES, (0.0, 0.0, 0.0), 10)
    with pytest.raises(ValueError, match="rank 2 of world size 2"):
        WeightedMixSampler(SIZES, WEIGHTS, 10, rank=2, world_size=2)
    with pytest.raises(ValueError, match="sizes"):
        WeightedMixSampler((3, 0), (1.0, 1.0), 10)


def test_mixed_dataset_forwards_index_and_epoch_to_the_right_child() -> None:
    mixed = MixedDataset([_Items("a", 2), _Items("b", 3)])
    assert len(mixed) == 5
    assert mixed.sizes == [2, 3]
    assert mixed[(0, 4)] == ("a", 0, 4)
    assert mixed[(1, 0)] == ("a", 1, 0)
    assert mixed[(2, 1)] == ("b", 0, 1)
    assert mixed[4] == ("b", 2, 0)
    assert mixed.locate(3) == (1, 1)
    with pytest.raises(IndexError, match="outside"):
        mixed[5]
    with pytest.raises(ValueError, match="empty"):
        MixedDataset([_Items("a", 2), _Items("b", 0)])
