"""OccupancyPictures and Throughput through a real Trainer on synthetic samples (the demo config
writing its pictures into an offline wandb run: tests/cli/test_demo_config.py)."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
from ops_synthetic import SyntheticDataModule, _make_network_config, short_fit_trainer
from PIL import Image

from queryocc_pl.callbacks import OccupancyPictures, Throughput
from queryocc_pl.model.lightning_module import QueryOccModule


def test_pictures_go_to_png_with_a_csv_logger_and_throughput_is_logged(tmp_path: Path) -> None:
    module = QueryOccModule(network=_make_network_config(), warmup_steps=1)
    pictures, throughput = OccupancyPictures(every_n_steps=2, panel_px=64), Throughput()
    trainer = short_fit_trainer(tmp_path, [pictures, throughput], pl.loggers.CSVLogger(tmp_path))
    trainer.fit(module, datamodule=SyntheticDataModule(n_train=4, batch_size=2))

    assert [(k, s) for k, s, _ in pictures.sent] == [("pictures/train", 2), ("pictures/val", 2)]
    files = sorted((Path(trainer.log_dir) / "pictures").glob("*.png"))
    assert [f.name for f in files] == [
        "pictures_train_step0000002.png",
        "pictures_val_step0000002.png",
    ]
    strip = np.asarray(Image.open(files[1]))
    assert strip.shape == (64, 4 * 64 + 3 * 4, 3)  # prediction | GT | PCA of G | PCA of Z
    gt_panel = strip[:, 68:132]
    assert (gt_panel == [255, 0, 255]).all(axis=-1).mean() > 0.5  # the driveable ground layer
    assert module.training  # drawing restored the training mode
    # one interval (step 1 -> step 2) of 2 samples x 256 queries
    assert throughput.last["train/queries_per_s"] == pytest.approx(
        256 * throughput.last["train/samples_per_s"]
    )
    assert throughput.last["train/samples_per_s"] > 0
    assert "train/samples_per_s" in trainer.logged_metrics


def test_pictures_go_to_tensorboard(tmp_path: Path) -> None:
    module = QueryOccModule(network=_make_network_config(), warmup_steps=1)
    pictures = OccupancyPictures(every_n_steps=0, panel_px=32)
    logger = pl.loggers.TensorBoardLogger(tmp_path, name="tb")
    trainer = short_fit_trainer(tmp_path, [pictures], logger)
    trainer.fit(module, datamodule=SyntheticDataModule(n_train=4, batch_size=2))
    assert pictures.sent == [("pictures/val", 2, ["tensorboard"])]
    assert list(Path(logger.log_dir).glob("events.out.tfevents.*"))


def test_bad_arguments_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="every_n_steps must be >= 0"):
        OccupancyPictures(every_n_steps=-1)
