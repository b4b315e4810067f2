"""QueryOccDataModule.setup: each Lightning stage builds exactly the sets it needs."""

from __future__ import annotations

from pathlib import Path
from unittest import mock

import lightning.pytorch as pl
import pytest
import torch
from torch.utils.data import TensorDataset

from queryocc_pl.data.base_datamodule import QueryOccDataModule
from queryocc_pl.data.mixed_datamodule import MixedDataModule
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.errors import ConfigError
from queryocc_pl.model.config import load_network_config
from queryocc_pl.model.lightning_module import QueryOccModule
from queryocc_pl.supervision.config import SupervisionConfig

MODEL_CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "model"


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


def _make_fast_dev_trainer(root: Path) -> pl.Trainer:
    """One step of fit on CPU, nothing written."""
    return pl.Trainer(
        default_root_dir=root,
        accelerator="cpu",
        fast_dev_run=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )


@pytest.mark.parametrize(
    ("image_size", "depth_stride", "expected"),
    [
        (
            (96, 256),
            16,
            "data.supervision.depth_stride 16 differs from model.network.encoder.feature_stride 8",
        ),
        ((90, 250), 8, r"data.image_size \[90, 250\] \(h, w\) is not divisible by 16"),
    ],
    ids=["depth-stride", "image-size"],
)
def test_a_stride_mismatch_is_refused_by_fit_before_any_step(
    simtown_root: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    image_size: tuple[int, int],
    depth_stride: int,
    expected: str,
) -> None:
    """A Python-API run (no CLI): ``trainer.fit`` with the tiny model (encoder stride 8) on the
    demo world refuses the datamodule at setup, before a set is built or a step is run."""
    network = load_network_config(MODEL_CONFIGS / "tiny.yaml")
    assert network.encoder.feature_stride == 8
    model = QueryOccModule(network=network)
    dm = NuScenesDataModule(
        dataroot=str(simtown_root),
        version="v1.0-simtown",
        image_size=image_size,
        supervision=SupervisionConfig(depth_stride=depth_stride),
        num_workers=0,
        pin_memory=False,
    )
    trainer = _make_fast_dev_trainer(tmp_path)
    steps: list[int] = []
    training_step = QueryOccModule.training_step

    def counted_step(self: QueryOccModule, *args: object, **kwargs: object) -> object:
        steps.append(1)
        return training_step(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(QueryOccModule, "training_step", counted_step)
    with (
        mock.patch.object(NuScenesDataModule, "_split_dataset") as built,
        pytest.raises(ConfigError, match=expected),
    ):
        trainer.fit(model, datamodule=dm)
    assert not built.called
    assert steps == []


def test_a_mixture_refuses_the_child_whose_stride_does_not_fit(
    simtown_root: Path, tmp_path: Path
) -> None:
    """``MixedDataModule.setup`` checks each child against the model (the children have no
    trainer of their own), naming the child."""
    model = QueryOccModule(network=load_network_config(MODEL_CONFIGS / "tiny.yaml"))

    def child(depth_stride: int) -> NuScenesDataModule:
        return NuScenesDataModule(
            dataroot=str(simtown_root),
            version="v1.0-simtown",
            image_size=(96, 256),
            supervision=SupervisionConfig(depth_stride=depth_stride),
            num_workers=0,
            pin_memory=False,
        )

    dm = MixedDataModule(datasets=[child(8), child(16)])
    trainer = _make_fast_dev_trainer(tmp_path)
    with (
        mock.patch.object(NuScenesDataModule, "_split_dataset") as built,
        pytest.raises(ConfigError, match=r"data\.datasets\[1\]\.supervision\.depth_stride 16"),
    ):
        trainer.fit(model, datamodule=dm)
    assert not built.called
