"""QueryOccModule: training step, evaluation through the Trainer, test report, predictions."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import ops_synthetic
import pytest
import torch
from ops_synthetic import SyntheticDataModule, _make_network_config, _make_sample

from queryocc_pl.callbacks import OccupancyPredictionWriter
from queryocc_pl.classes import OCC3D_CLASS_NAMES, TRAIN_TO_OCC3D
from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.metrics.report import SCALAR_KEYS
from queryocc_pl.model.lightning_module import QueryOccModule
from queryocc_pl.model.nonfinite import NonFiniteLossError
from queryocc_pl.supervision.losses import LossOutput
from queryocc_pl.supervision.model_outputs import QueryOutputs


def _make_trainer(tmp_path: Path, **kw) -> pl.Trainer:
    return pl.Trainer(
        default_root_dir=tmp_path,
        accelerator="cpu",
        max_steps=2,
        limit_val_batches=1,
        logger=pl.loggers.CSVLogger(tmp_path),
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        **kw,
    )


def test_fit_test_and_predict_through_the_trainer(tmp_path: Path) -> None:
    module = QueryOccModule(network=_make_network_config(), warmup_steps=1, eval_chunk_size=100_000)
    before = [p.detach().clone() for p in module.parameters()]
    trainer = _make_trainer(tmp_path)
    datamodule = SyntheticDataModule(n_train=4, n_val=1, n_test=1, batch_size=2)
    trainer.fit(module, datamodule=datamodule)
    changed = sum(
        not torch.equal(a, b.detach()) for a, b in zip(before, module.parameters(), strict=True)
    )
    assert changed > 0.9 * len(before)
    logged = trainer.logged_metrics
    assert {
        "train/loss",
        "train/loss_occ",
        "train/loss_sem",
        "train/loss_nuscenes",
        "train/loss_av2",
    } <= set(logged)
    assert "val/RayIoU" in logged
    assert "val/mIoU" in logged

    trainer.test(module, datamodule=datamodule)
    report = json.loads((Path(trainer.log_dir) / "test_metrics.json").read_text())
    for key in ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "mIoU", "mIoU_dynamic", "IoU_geo"):
        assert key in report
        assert report[key] is None or 0.0 <= report[key] <= 1.0
    assert report["protocol"] == "self_supervised"
    assert set(report["per_class"]) >= {"car", "driveable_surface", "free"}

    out = tmp_path / "preds"
    trainer.callbacks.append(OccupancyPredictionWriter(output_dir=str(out)))
    trainer.predict(module, datamodule=datamodule, return_predictions=False)
    pred = np.load(out / "token200.npz")["pred"]
    assert pred.dtype == np.uint8
    assert pred.shape == (200, 200, 16)
    assert set(np.unique(pred)) <= set(TRAIN_TO_OCC3D) | {17}


def test_predict_voxels_thresholds_occupancy_and_maps_classes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    module = QueryOccModule(network=_make_network_config(), occ_threshold=0.5)
    sample = _make_sample(0)
    scene = module.network.encode_scene(
        CameraRig(
            sample.images.unsqueeze(0),
            torch.ones(1, 2, dtype=torch.bool),
            sample.intrinsics.unsqueeze(0),
            sample.ego_SE3_cam.unsqueeze(0),
            torch.zeros(1, 2),
        )
    )

    def fake_decode(scene, queries, chunk_size=None):
        x = queries[..., 0]
        sem = torch.zeros(*x.shape, 15)
        sem[..., 3] = 1.0  # trained id 3 = car
        return QueryOutputs(occ_logit=torch.where(x > 0, 5.0, -5.0), sem_logits=sem)

    monkeypatch.setattr(module.network, "decode", fake_decode)
    labels = module.predict_voxels(scene)
    assert labels.shape == (1, 200, 200, 16)
    assert (labels[0, 100:] == TRAIN_TO_OCC3D[3]).all()
    assert (labels[0, :100] == 17).all()


def test_nonfinite_loss_skips_the_step_then_aborts(monkeypatch: pytest.MonkeyPatch) -> None:
    module = QueryOccModule(network=_make_network_config(), max_nonfinite_steps=2)
    zero = torch.zeros((), requires_grad=True)

    def bad_loss(*args, **kwargs) -> LossOutput:
        return LossOutput(
            total=zero * 0, terms={}, present={}, per_sample=torch.zeros(1), finite=False
        )

    monkeypatch.setattr(module, "_loss", bad_loss)
    monkeypatch.setattr(module, "log", lambda *a, **k: None)
    from queryocc_pl.data import collate_samples

    batch = collate_samples([_make_sample(0, eval_targets=False)])
    loss = module.training_step(batch, 0)
    # an exact zero over every head (DDP refuses None and needs a gradient for every parameter)
    assert loss.item() == 0.0
    assert loss.grad_fn is not None
    loss.backward()
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    assert len(grads) == len(list(module.parameters()))
    assert all(float(g.abs().sum()) == 0.0 for g in grads)
    # ... and the optimiser skips the step: no update, no momentum, no weight decay
    optimizer = torch.optim.AdamW(module.parameters(), lr=1.0, weight_decay=0.1)
    before = [p.detach().clone() for p in module.parameters()]
    module.on_before_optimizer_step(optimizer)
    optimizer.step()
    assert all(torch.equal(a, p) for a, p in zip(before, module.parameters(), strict=True))
    assert not optimizer.state
    with pytest.raises(NonFiniteLossError, match="2 consecutive non-finite"):
        module.training_step(batch, 1)


def test_undefined_metrics_are_null_in_the_report_and_not_logged(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ground truth and prediction hold only driveable_surface (the car column removed): every
    dynamic class is absent, so mIoU_dynamic and RayIoU_dynamic are undefined (NaN) -- null in
    test_metrics.json and absent from the logged metrics, not 0.0."""
    make_sample = ops_synthetic._make_sample

    def without_car(*args, **kwargs):  # type: ignore[no-untyped-def]
        sample = make_sample(*args, **kwargs)
        if sample.occ3d_semantics is not None:
            sample.occ3d_semantics[sample.occ3d_semantics == 4] = 17
        return sample

    monkeypatch.setattr(ops_synthetic, "_make_sample", without_car)
    ground = torch.full((1, 200, 200, 16), 17, dtype=torch.uint8)
    ground[..., 2] = 11  # the synthetic ground layer: a perfect prediction
    module = QueryOccModule(network=_make_network_config(), eval_protocol="occ3d")
    # probability 1 where the ground is, 0 elsewhere: every threshold predicts exactly it
    occupied = (ground != 17).float()
    monkeypatch.setattr(module, "voxel_outputs", lambda scene: (occupied, ground))
    trainer = _make_trainer(tmp_path)
    trainer.test(module, datamodule=SyntheticDataModule(n_test=1))
    report = json.loads((Path(trainer.log_dir) / "test_metrics.json").read_text())
    logged = trainer.logged_metrics
    assert report["mIoU_dynamic"] is None
    assert report["RayIoU_dynamic"] is None
    assert "test/mIoU_dynamic" not in logged
    assert "test/RayIoU_dynamic" not in logged
    assert report["per_class"]["car"] == {
        "IoU": None,
        "RayIoU@1": None,
        "RayIoU@2": None,
        "RayIoU@4": None,
    }
    # the defined ones are logged with the report's values (driveable_surface only: 1.0)
    assert report["mIoU"] == 1.0
    assert report["per_class"]["driveable_surface"]["IoU"] == 1.0
    for key in SCALAR_KEYS:
        if report[key] is None:
            assert f"test/{key}" not in logged, key
        else:
            assert float(logged[f"test/{key}"]) == pytest.approx(report[key], abs=1e-6), key
    assert set(report["per_class"]) == set(OCC3D_CLASS_NAMES)


def test_checkpoints_hold_the_network_only_and_load_back(tmp_path: Path) -> None:
    """The evaluators' metric states are not persistent: a checkpoint's state_dict holds the
    network's tensors alone (as before evaluation moved into ``StageEvaluator``), and loads back
    with ``weights_only`` to identical tensors."""
    module = QueryOccModule(network=_make_network_config(), threshold_sweep=[0.3, 0.5])
    assert all(name.startswith("network.") for name in module.state_dict())
    checkpoint = {
        "state_dict": module.state_dict(),
        "hyper_parameters": dict(module.hparams),
        "pytorch-lightning_version": pl.__version__,
    }
    path = tmp_path / "module.ckpt"
    torch.save(checkpoint, path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        loaded = QueryOccModule.load_from_checkpoint(path, weights_only=True)
    assert loaded.hparams.threshold_sweep == [0.3, 0.5]
    assert loaded.state_dict().keys() == module.state_dict().keys()
    for name, tensor in module.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], tensor), name
