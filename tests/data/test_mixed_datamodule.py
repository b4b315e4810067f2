"""MixedDataModule with in-memory children: checks, setup, mixed batches, rank shares, prepare."""

from __future__ import annotations

from collections import Counter
from types import SimpleNamespace

import pytest
import torch
from torch.utils.data import Dataset

from queryocc_pl.data.base_datamodule import QueryOccDataModule
from queryocc_pl.data.batch import QueryOccSample
from queryocc_pl.data.mixed_datamodule import MixedDataModule
from queryocc_pl.data.sampling import unpack_index

Q = 16


def _make_sample(name: str, n_cams: int, index: int, hw: tuple[int, int]) -> QueryOccSample:
    h, w = hw
    return QueryOccSample(
        images=torch.full((n_cams, 3, h, w), float(index)),
        intrinsics=torch.eye(3).expand(n_cams, 3, 3).clone(),
        ego_SE3_cam=torch.eye(4).expand(n_cams, 4, 4).clone(),
        cam_time_s=torch.zeros(n_cams),
        queries=torch.zeros(Q, 4),
        occ=torch.zeros(Q),
        sem=torch.full((Q,), -1, dtype=torch.int64),
        depth=torch.zeros(n_cams, h // 16, w // 16),
        dataset=name,
        token=f"{name}-{index}",
    )


class _FakeDataset(Dataset[QueryOccSample]):
    def __init__(self, name: str, n: int, n_cams: int, hw: tuple[int, int]) -> None:
        self.name, self.n, self.n_cams, self.hw = name, n, n_cams, hw
        self.epochs: list[int] = []

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, item: int | tuple[int, int]) -> QueryOccSample:
        index, epoch = unpack_index(item)
        self.epochs.append(epoch)
        return _make_sample(self.name, self.n_cams, index, self.hw)


class _FakeDataModule(QueryOccDataModule):
    def __init__(self, name: str, n: int, n_cams: int, image_size=(32, 64)) -> None:
        super().__init__(batch_size=1, num_workers=0)
        self.dataset_name, self.n, self.n_cams = name, n, n_cams
        self.image_size = tuple(image_size)
        self.calls: list[str] = []

    def prepare_data(self) -> None:
        self.calls.append("prepare_data")

    def setup(self, stage: str | None = None) -> None:
        self.calls.append(f"setup:{stage}")
        self.train_set = _FakeDataset(self.dataset_name, self.n, self.n_cams, self.image_size)
        self.val_set = _FakeDataset(f"{self.dataset_name}-val", 2, self.n_cams, self.image_size)
        self.test_set = self.val_set
        self.predict_set = self.val_set


def _make_children(**sizes) -> list[_FakeDataModule]:
    return [
        _FakeDataModule("nusc", 40, 6, **sizes),
        _FakeDataModule("av2", 30, 7),
        _FakeDataModule("nuplan", 20, 8),
    ]


def _make_mixed(**kw) -> MixedDataModule:
    kw.setdefault("datasets", _make_children())
    kw.setdefault("weights", [0.5, 0.25, 0.25])
    return MixedDataModule(batch_size=4, num_workers=0, pin_memory=False, seed=3, **kw)


def test_children_with_different_image_sizes_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"same image_size.*'nusc'.*\[48, 64\].*'av2'.*\[32, 64\]"):
        _make_mixed(datasets=_make_children(image_size=(48, 64)))


def test_bad_weights_and_eval_index_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="3 datasets but 2 weights"):
        _make_mixed(weights=[1.0, 1.0])
    with pytest.raises(ValueError, match="weights must be >= 0"):
        _make_mixed(weights=[1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="eval_dataset=3 but there are 3 datasets"):
        _make_mixed(eval_dataset=3)
    with pytest.raises(ValueError, match="'datasets' is empty"):
        _make_mixed(datasets=[])


def test_setup_concatenates_train_sets_and_evaluates_on_one_child() -> None:
    children = _make_children()
    dm = _make_mixed(datasets=children, eval_dataset=1)
    dm.prepare_data()
    assert [c.calls for c in children] == [["prepare_data"]] * 3
    dm.setup("fit")
    assert len(dm.train_set) == 90
    assert dm.val_set is children[1].val_set
    dm.setup("test")
    assert dm.test_set is children[1].test_set
    assert children[0].calls == ["prepare_data", "setup:fit"]  # only the evaluator sets up test
    assert children[1].calls[-1] == "setup:test"
    val = next(iter(dm.val_dataloader()))
    assert val.dataset == ["av2-val"]


def test_train_batches_mix_datasets_pad_cameras_and_keep_the_weights() -> None:
    dm = _make_mixed(samples_per_epoch=400)  # 100 batches of 4
    dm.setup("fit")
    loader = dm.train_dataloader()
    assert len(loader) == 100
    names: Counter[str] = Counter()
    mixed_batches = 0
    n_cams = {"nusc": 6, "av2": 7, "nuplan": 8}
    for batch in loader:
        names.update(batch.dataset)
        mixed_batches += len(set(batch.dataset)) > 1
        assert batch.camera_mask.sum(dim=1).tolist() == [n_cams[d] for d in batch.dataset]
        assert batch.images.shape[1] == max(n_cams[d] for d in batch.dataset)
    assert sum(names.values()) == 400
    assert abs(names["nusc"] / 400 - 0.5) < 0.08  # 3 sigma = 0.075
    assert abs(names["av2"] / 400 - 0.25) < 0.07
    assert mixed_batches > 50
    # the epoch reaches the children (their query draws are seeded by it)
    for child in dm.datasets:
        child.train_set.epochs.clear()
    loader.sampler.set_epoch(2)
    next(iter(loader))
    epochs = [e for child in dm.datasets for e in child.train_set.epochs]
    assert epochs == [2, 2, 2, 2]


def test_rank_and_world_size_come_from_the_trainer() -> None:
    streams = []
    for rank in (0, 1):
        dm = _make_mixed(samples_per_epoch=60)
        dm.trainer = SimpleNamespace(global_rank=rank, world_size=2)  # as Lightning sets it
        dm.setup("fit")
        sampler = dm.train_dataloader().sampler
        assert (sampler.rank, sampler.num_replicas, len(sampler)) == (rank, 2, 30)
        streams.append([i for i, _ in sampler])
    assert not set(streams[0]) & set(streams[1])
    single = _make_mixed(samples_per_epoch=60)
    single.setup("fit")
    whole = [i for i, _ in single.train_dataloader().sampler]
    assert whole[0::2] == streams[0]
    assert whole[1::2] == streams[1]
