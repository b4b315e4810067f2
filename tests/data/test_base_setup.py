"""QueryOccDataModule.setup: each Lightning stage builds exactly the sets it needs."""

from __future__ import annotations

import pytest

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
