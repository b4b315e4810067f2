"""``predict`` through ``OccupancyPredictionWriter``: ``<token>.npz`` equal to a plain reference
(threshold and arg-max of the network's voxel outputs), pictures beside them only when asked,
``predict_report.json``, and ``predict_step`` writing nothing by itself."""

from __future__ import annotations

import json
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from ops_synthetic import SyntheticDataModule, _make_network_config
from PIL import Image

from queryocc_pl.callbacks import OccupancyPredictionWriter
from queryocc_pl.classes import TRAIN_TO_OCC3D
from queryocc_pl.evaluation.prediction import OccupancyPrediction
from queryocc_pl.model.lightning_module import QueryOccModule
from queryocc_pl.viz import semantic_top_view

CHUNK = 320_000


def _make_trainer(tmp_path: Path, *callbacks: pl.Callback, **kw: object) -> pl.Trainer:
    return pl.Trainer(
        accelerator="cpu",
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=tmp_path,
        callbacks=list(callbacks),
        **kw,  # type: ignore[arg-type]
    )


def _reference_labels(
    module: QueryOccModule, datamodule: SyntheticDataModule
) -> dict[str, np.ndarray]:
    """token -> (200, 200, 16) Occ3D labels: sigmoid(occ) > threshold, else 17; the semantic
    arg-max mapped to Occ3D ids in numpy (the plain twin of ``predict_voxels``)."""
    datamodule.setup("predict")
    module.eval()
    labels = {}
    train_to_occ3d = np.asarray(TRAIN_TO_OCC3D, dtype=np.uint8)
    with torch.no_grad():
        for batch in datamodule.predict_dataloader():
            scene = module.encode(batch)
            queries = module.voxel_queries.unsqueeze(0).expand(batch.batch_size, -1, -1)
            out = module.network.decode(scene, queries, chunk_size=CHUNK)
            occupied = torch.sigmoid(out.occ_logit.float()).numpy() > 0.5
            semantic = train_to_occ3d[out.sem_logits.numpy().argmax(axis=-1)]
            grids = np.where(occupied, semantic, 17).astype(np.uint8).reshape(-1, 200, 200, 16)
            labels.update(zip(batch.token, grids, strict=True))
    module.train()
    return labels


def test_the_writer_writes_the_reference_labels_and_no_pictures_by_default(
    tmp_path: Path,
) -> None:
    torch.manual_seed(0)
    module = QueryOccModule(network=_make_network_config(), eval_chunk_size=CHUNK)
    datamodule = SyntheticDataModule(n_test=2, eval_batch_size=2)
    expected = _reference_labels(module, datamodule)
    assert len(expected) == 2
    out = tmp_path / "pred"
    trainer = _make_trainer(tmp_path, OccupancyPredictionWriter(output_dir=str(out)))
    (prediction,) = trainer.predict(module, datamodule=datamodule)
    assert isinstance(prediction, OccupancyPrediction)
    assert prediction.tokens == ["token200", "token201"]
    assert prediction.labels.dtype == torch.uint8
    assert sorted(p.name for p in out.iterdir()) == [
        "predict_report.json",
        "token200.npz",
        "token201.npz",
    ]
    for token, reference in expected.items():
        with np.load(out / f"{token}.npz") as data:
            assert data.files == ["pred"]
            assert data["pred"].dtype == np.uint8
            np.testing.assert_array_equal(data["pred"], reference)
    # the labels are not a constant grid (the comparison would prove little otherwise)
    assert len(np.unique(expected["token200"])) > 1
    report = json.loads((out / "predict_report.json").read_text())
    assert report == {
        "num_samples": 2,
        "bad_samples": 0,
        "bad_tokens": [],
        "tokens": ["token200", "token201"],
    }


def test_pictures_switch_writes_a_top_view_and_a_camera_overlay(tmp_path: Path) -> None:
    out = tmp_path / "pred"
    module = QueryOccModule(network=_make_network_config())
    writer = OccupancyPredictionWriter(output_dir=str(out), pictures=True)
    trainer = _make_trainer(tmp_path, writer, limit_predict_batches=1)
    trainer.predict(module, datamodule=SyntheticDataModule(n_test=1), return_predictions=False)
    assert sorted(p.name for p in out.iterdir()) == [
        "predict_report.json",
        "token200.npz",
        "token200_cam.png",
        "token200_top.png",
    ]
    labels = np.load(out / "token200.npz")["pred"]
    top = np.asarray(Image.open(out / "token200_top.png"))
    np.testing.assert_array_equal(top, semantic_top_view(labels))
    cam = np.asarray(Image.open(out / "token200_cam.png"))
    assert cam.shape == (32, 64, 3)


def test_default_folder_is_the_log_dir_predictions(tmp_path: Path) -> None:
    module = QueryOccModule(network=_make_network_config())
    trainer = _make_trainer(tmp_path, OccupancyPredictionWriter(), limit_predict_batches=1)
    trainer.predict(module, datamodule=SyntheticDataModule(n_test=1), return_predictions=False)
    assert Path(trainer.log_dir) == tmp_path  # no logger: the default root dir
    assert (tmp_path / "predictions" / "token200.npz").is_file()
    assert (tmp_path / "predictions" / "predict_report.json").is_file()


def test_without_a_writer_predict_returns_labels_and_writes_nothing(tmp_path: Path) -> None:
    module = QueryOccModule(network=_make_network_config())
    trainer = _make_trainer(tmp_path / "root", limit_predict_batches=1)
    with pytest.warns(UserWarning, match="without a prediction writer: no file is written"):
        (prediction,) = trainer.predict(module, datamodule=SyntheticDataModule(n_test=1))
    assert prediction.tokens == ["token200"]
    assert tuple(prediction.labels.shape) == (1, 200, 200, 16)
    assert prediction.bad_tokens == []
    assert not list(tmp_path.rglob("*.npz"))
