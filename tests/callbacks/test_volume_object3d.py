"""VolumeObject3D through a real Trainer with an offline WandbLogger: the run's files hold the
two 3D objects (prediction, ground truth) with the voxels' palette colours and the ego box."""

from __future__ import annotations

import json
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
from ops_synthetic import SyntheticDataModule, _make_network_config

from queryocc_pl.callbacks.volume_object3d import VolumeObject3D, surface_voxel_points
from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.model.lightning_module import QueryOccModule
from queryocc_pl.viz.palette import OCC3D_PALETTE

CAR = OCC3D_CLASS_NAMES.index("car")
ROAD = OCC3D_CLASS_NAMES.index("driveable_surface")


def _make_block_labels() -> np.ndarray:
    """A 3x3x3 block of car voxels on the grid's floor, the rest free."""
    labels = np.full((200, 200, 16), 17, dtype=np.uint8)
    labels[100:103, 100:103, 0:3] = CAR
    return labels


def test_surface_voxel_points_drop_the_hidden_centre_and_carry_colours() -> None:
    points = surface_voxel_points(_make_block_labels())
    assert points.shape == (26, 6)  # 27 voxels, the centre one has no free neighbour
    # the middle voxel (101, 101, 1) has centre (0.6, 0.6, -0.2) m
    assert not np.any(np.all(np.isclose(points[:, :3], [0.6, 0.6, -0.2]), axis=1))
    np.testing.assert_array_equal(points[:, 3:], np.tile(OCC3D_PALETTE[CAR], (26, 1)))
    mask = np.zeros((200, 200, 16), dtype=bool)
    mask[100, 100, 0] = True
    assert surface_voxel_points(_make_block_labels(), mask).shape == (1, 6)
    assert surface_voxel_points(_make_block_labels(), max_points=5).shape == (5, 6)


def test_bad_arguments_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="max_points and every_n_validations must be >= 1"):
        VolumeObject3D(max_points=0)


def test_validation_logs_object3d_to_an_offline_wandb_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("WANDB_MODE", "offline")
    module = QueryOccModule(network=_make_network_config(), warmup_steps=1)
    volumes = VolumeObject3D(max_points=50_000)
    logger = pl.loggers.WandbLogger(project="queryocc-test", save_dir=str(tmp_path))
    trainer = pl.Trainer(
        default_root_dir=tmp_path,
        accelerator="cpu",
        max_steps=1,
        val_check_interval=1,
        limit_val_batches=1,
        num_sanity_val_steps=1,
        logger=logger,
        callbacks=[volumes],
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(module, datamodule=SyntheticDataModule(n_train=2, batch_size=1))
    run_dir = Path(logger.experiment.dir).parent
    logger.experiment.finish()

    # once per validation run, not in the sanity check
    assert [(key, step) for key, step, _ in volumes.sent] == [
        ("volume/val_pred", 1),
        ("volume/val_gt", 1),
    ]
    files = sorted((run_dir / "files" / "media" / "object3D" / "volume").glob("*.pts.json"))
    assert [f.name.split("_", 2)[:2] for f in files] == [["val", "gt"], ["val", "pred"]]
    gt = json.loads(files[0].read_text())
    points = np.asarray(gt["points"], dtype=np.float64)
    # the synthetic validation GT (ops_synthetic, sample 100): the driveable layer at z index 2
    # (its car block lies beyond the grid), every voxel of it visible, at z = -1 + 2.5 * 0.4 m
    colours = {tuple(c) for c in points[:, 3:].astype(int).tolist()}
    assert colours == {tuple(OCC3D_PALETTE[ROAD])}
    assert len(points) == volumes.sent[1][2] == 200 * 200
    np.testing.assert_allclose(points[:, 2], 0.0, atol=1e-5)
    assert gt["boxes"][0]["label"] == "ego"
    assert len(gt["boxes"][0]["corners"]) == 8
