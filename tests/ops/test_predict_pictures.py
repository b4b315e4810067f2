"""`predict` with ``predict_pictures``: a top view and a camera overlay beside each `.npz`."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import numpy as np
from ops_synthetic import SyntheticDataModule, _make_network_config
from PIL import Image

from queryocc_pl.model.lightning_module import QueryOccModule
from queryocc_pl.viz import semantic_top_view


def test_predict_writes_top_view_and_camera_pictures(tmp_path: Path) -> None:
    out = tmp_path / "pred"
    module = QueryOccModule(
        network=_make_network_config(), predict_dir=str(out), predict_pictures=True
    )
    trainer = pl.Trainer(
        accelerator="cpu",
        logger=False,
        limit_predict_batches=1,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=tmp_path,
    )
    written = trainer.predict(module, datamodule=SyntheticDataModule(n_test=1))
    assert sorted(Path(p).name for p in written[0]) == [
        "token200.npz",
        "token200_cam.png",
        "token200_top.png",
    ]
    labels = np.load(out / "token200.npz")["pred"]
    top = np.asarray(Image.open(out / "token200_top.png"))
    np.testing.assert_array_equal(top, semantic_top_view(labels))
    cam = np.asarray(Image.open(out / "token200_cam.png"))
    assert cam.shape == (32, 64, 3)
