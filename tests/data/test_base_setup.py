"""QueryOccDataModule.setup: each Lightning stage builds exactly the sets it needs."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import TensorDataset

from queryocc_pl.data.base_datamodule import QueryOccDataModule


class _RecordingDataModule(QueryOccDataModule):
    def __init__(self) -> None:
        super().__init__(num_workers=0, pin_memory=False)
        self.built: list[str] = []

    def _split_dataset(self, role: str) -> list[str]:  # type: ignore[override]
        self.built.append(role)
        return [role]


@pytest.mark.parametrize(
    ("stage", "expected"),
    [
        ("fit", ["train", "val"]),
        ("validate", ["val"]),
        ("test", ["test"]),
        ("predict", ["predict"]),
        (None, ["train", "val", "test", "predict"]),
    ],
)
def test_stage_builds_its_sets_only(stage: str | None, expected: list[str]) -> None:
    dm = _RecordingDataModule()
    dm.setup(stage)
    assert dm.built == expected
    for role in ("train", "val", "test", "predict"):
        assert getattr(dm, f"{role}_set") == ([role] if role in expected else None)


def test_unknown_stage_names_the_stage() -> None:
    with pytest.raises(ValueError, match="unknown stage 'tune'"):
        _RecordingDataModule().setup("tune")


def test_missing_split_dataset_is_a_clear_error() -> None:
    with pytest.raises(NotImplementedError, match="QueryOccDataModule must implement"):
        QueryOccDataModule(num_workers=0).setup("fit")


def test_an_eval_set_smaller_than_the_world_is_a_clear_error_on_every_rank() -> None:
    """Under DDP a rank with no evaluation batch would hang the others' all-gather."""

    class _Trainer:
        global_rank, world_size = 1, 2

    class _OneSample(QueryOccDataModule):
        def _split_dataset(self, role: str) -> TensorDataset:  # type: ignore[override]
            return TensorDataset(torch.zeros(1))

    dm = _OneSample(batch_size=1, eval_batch_size=1, num_workers=0, pin_memory=False)
    dm.setup("fit")
    dm.trainer = _Trainer()  # type: ignore[assignment]
    with pytest.raises(ValueError, match="the val set has 1 sample\\(s\\) for 2 processes"):
        dm.val_dataloader()
    assert len(dm.train_dataloader()) == 1  # training shares are padded: one each
    _Trainer.global_rank, _Trainer.world_size = 0, 1
    assert len(dm.val_dataloader()) == 1
