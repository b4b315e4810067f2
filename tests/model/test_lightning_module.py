"""QueryOccModule: training step, evaluation through the Trainer, test report, predictions."""

from __future__ import annotations

import json
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from queryocc_pl.classes import TRAIN_TO_OCC3D
from queryocc_pl.data import QueryOccSample
from queryocc_pl.data.base_datamodule import QueryOccDataModule
from queryocc_pl.data.sampling import unpack_index
from queryocc_pl.model.config import (
    BEVConfig,
    DecoderConfig,
    EncoderConfig,
    LCSConfig,
    NetworkConfig,
)
from queryocc_pl.model.lightning_module import NonFiniteLossError, QueryOccModule
from queryocc_pl.supervision.losses import LossOutput


def _make_network_config() -> NetworkConfig:
    return NetworkConfig(
        hidden_dim=16,
        encoder=EncoderConfig(backbone="regnetx_002", pretrained=False, calib_hidden_dim=8),
        lcs=LCSConfig(n_depth_bins=8, grid_size=32, fourier_bands=4),
        bev=BEVConfig(
            n_resblocks=1, n_deformable_layers=1, attention_strides=(2,), n_heads=2, n_points=2
        ),
        decoder=DecoderConfig(n_offsets=2, n_refine_blocks=1, fourier_bands=4, vfm_dim=0),
    )


def _make_sample(
    i: int, n_cams: int = 2, q: int = 512, eval_targets: bool = True
) -> QueryOccSample:
    g = torch.Generator().manual_seed(i)
    intrinsics = torch.tensor([[40.0, 0.0, 32.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]]).repeat(
        n_cams, 1, 1
    )
    ego_SE3_cam = torch.eye(4).repeat(n_cams, 1, 1)
    # camera looking along ego +x: cam z = ego x, cam x = -ego y, cam y = -ego z
    ego_SE3_cam[:, :3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    ego_SE3_cam[:, 2, 3] = 1.5
    semantics = torch.full((200, 200, 16), 17, dtype=torch.uint8)
    semantics[:, :, 2] = 11  # a driveable ground layer at z in [-0.2, 0.2)
    extra = (
        {
            "occ3d_semantics": semantics,
            "mask_camera": torch.ones(200, 200, 16, dtype=torch.bool),
            "ray_origins": torch.tensor([[0.9, 0.0, 1.8]], dtype=torch.float64),
        }
        if eval_targets
        else {}
    )
    return QueryOccSample(
        images=torch.randn(n_cams, 3, 32, 64, generator=g),
        intrinsics=intrinsics,
        ego_SE3_cam=ego_SE3_cam,
        cam_time_s=torch.zeros(n_cams),
        queries=torch.randn(q, 4, generator=g) * torch.tensor([20.0, 20.0, 1.0, 0.5]),
        occ=(torch.arange(q) % 2).float(),
        sem=torch.where(torch.arange(q) % 2 == 1, torch.randint(0, 15, (q,), generator=g), -1),
        depth=torch.rand(n_cams, 2, 4, generator=g) * 30,
        dataset="nuscenes" if i % 2 == 0 else "av2",
        token=f"token{i}",
        **extra,
    )


class _ListDataset(Dataset):
    def __init__(self, samples: list[QueryOccSample]) -> None:
        self.samples = samples

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, item: int | tuple[int, int]) -> QueryOccSample:
        return self.samples[unpack_index(item)[0]]


class _ListDataModule(QueryOccDataModule):
    def __init__(self) -> None:
        super().__init__(batch_size=2, eval_batch_size=1, num_workers=0, pin_memory=False)

    def setup(self, stage: str | None = None) -> None:
        self.train_set = _ListDataset([_make_sample(i, eval_targets=False) for i in range(4)])
        self.val_set = _ListDataset([_make_sample(10)])
        self.test_set = _ListDataset([_make_sample(11)])
        self.predict_set = _ListDataset([_make_sample(12, eval_targets=False)])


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
    datamodule = _ListDataModule()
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
    module.hparams.predict_dir = str(out)
    trainer.predict(module, datamodule=datamodule)
    pred = np.load(out / "token12.npz")["pred"]
    assert pred.dtype == np.uint8
    assert pred.shape == (200, 200, 16)
    assert set(np.unique(pred)) <= set(TRAIN_TO_OCC3D) | {17}


def test_predict_voxels_thresholds_occupancy_and_maps_classes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    module = QueryOccModule(network=_make_network_config(), occ_threshold=0.5)
    scene = module.network.encode_scene(
        *[getattr(_make_sample(0), k).unsqueeze(0) for k in ("images",)],
        torch.ones(1, 2, dtype=torch.bool),
        _make_sample(0).intrinsics.unsqueeze(0),
        _make_sample(0).ego_SE3_cam.unsqueeze(0),
        torch.zeros(1, 2),
    )

    def fake_decode(scene, queries, chunk_size=None):
        x = queries[..., 0]
        sem = torch.zeros(*x.shape, 15)
        sem[..., 3] = 1.0  # trained id 3 = car
        return {"occ_logit": torch.where(x > 0, 5.0, -5.0), "sem_logits": sem}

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
    assert module.training_step(batch, 0) is None
    with pytest.raises(NonFiniteLossError, match="2 consecutive non-finite"):
        module.training_step(batch, 1)
