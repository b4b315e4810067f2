"""``LastCheckpoint``: the final ``last.ckpt`` holds the callbacks' states after the last
validation, also when that validation ran at the step ``last.ckpt`` had just been written."""

from __future__ import annotations

from pathlib import Path

import torch
from lightning.pytorch import Trainer
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.demos.boring_classes import BoringModel

from queryocc_pl.callbacks import LastCheckpoint


class _BetterEachValidation(BoringModel):
    """``val/score`` = the global step: every validation is a new best."""

    def validation_step(self, batch: torch.Tensor, batch_idx: int) -> None:
        self.log("val/score", float(self.global_step))


def _fit(root: Path, every_n_train_steps: int) -> tuple[ModelCheckpoint, Path]:
    best = ModelCheckpoint(
        dirpath=root, monitor="val/score", mode="max", filename="best-{step}", save_last=False
    )
    last = LastCheckpoint(every_n_train_steps=every_n_train_steps, dirpath=str(root))
    trainer = Trainer(
        default_root_dir=root,
        max_steps=4,
        val_check_interval=2,
        limit_val_batches=1,
        num_sanity_val_steps=0,
        callbacks=[best, last],
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(_BetterEachValidation())
    return best, root / "last.ckpt"


def _recorded_best(path: Path) -> str:
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    (state,) = [s for s in checkpoint["callbacks"].values() if s.get("monitor")]
    return Path(state["best_model_path"]).name


def test_a_validation_after_the_last_write_is_in_the_final_last_ckpt(tmp_path: Path) -> None:
    # written at steps 2 and 4, each before the validation of its step
    best, last = _fit(tmp_path / "every2", every_n_train_steps=2)
    assert sorted(p.name for p in last.parent.glob("best-*.ckpt")) == ["best-step=4.ckpt"]
    assert Path(best.best_model_path).name == "best-step=4.ckpt"
    assert _recorded_best(last) == "best-step=4.ckpt"  # not the deleted best-step=2
    assert torch.load(last, map_location="cpu", weights_only=True)["global_step"] == 4


def test_the_end_of_training_writes_the_final_step_once(tmp_path: Path) -> None:
    # never written on a step: the end of training writes it, after the last validation
    _, last = _fit(tmp_path / "every100", every_n_train_steps=100)
    assert _recorded_best(last) == "best-step=4.ckpt"
