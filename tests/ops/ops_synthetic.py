"""Tiny synthetic samples, datamodule and network for the operations tests (2 cores, CPU).

Importable by class path (``ops_synthetic.SyntheticDataModule``) so that ``queryocc-cli`` runs
under torchrun can use it: the DDP test puts this folder on ``PYTHONPATH``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from torch.utils.data import Dataset

from queryocc_pl.data import QueryOccSample
from queryocc_pl.data.base_datamodule import QueryOccDataModule
from queryocc_pl.data.sampling import unpack_index
from queryocc_pl.errors import InputFileMissingError
from queryocc_pl.model.config import (
    BEVConfig,
    DecoderConfig,
    EncoderConfig,
    LCSConfig,
    NetworkConfig,
)
from queryocc_pl.model.lightning_module import QueryOccModule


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


def short_fit_trainer(
    tmp_path: Path,
    callbacks: list[pl.Callback],
    logger: pl.loggers.Logger | bool = False,
    progress_bar: bool = False,
) -> pl.Trainer:
    """A CPU Trainer for callback tests: 2 steps, one validation batch at step 2, no sanity check,
    logging every step, no checkpoints or model summary."""
    return pl.Trainer(
        default_root_dir=tmp_path,
        accelerator="cpu",
        max_steps=2,
        val_check_interval=2,
        limit_val_batches=1,
        num_sanity_val_steps=0,
        log_every_n_steps=1,
        logger=logger,
        callbacks=callbacks,
        enable_checkpointing=False,
        enable_progress_bar=progress_bar,
        enable_model_summary=False,
    )


def _make_sample(i: int, epoch: int = 0, q: int = 256, eval_targets: bool = True) -> QueryOccSample:
    """Sample ``i``: 2 cameras of 32x64, ``q`` queries drawn from ``(i, epoch)``, a ground layer
    of GT plus one car column whose position depends on ``i`` (so test samples differ)."""
    g = torch.Generator().manual_seed(1000 * epoch + i)
    n_cams = 2
    intrinsics = torch.tensor([[40.0, 0.0, 32.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]]).repeat(
        n_cams, 1, 1
    )
    ego_SE3_cam = torch.eye(4).repeat(n_cams, 1, 1)
    ego_SE3_cam[:, :3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    ego_SE3_cam[:, 2, 3] = 1.5
    extra = {}
    if eval_targets:
        semantics = torch.full((200, 200, 16), 17, dtype=torch.uint8)
        semantics[:, :, 2] = 11
        semantics[110 + 5 * i : 115 + 5 * i, 95:105, 3:6] = 4
        extra = {
            "occ3d_semantics": semantics,
            "mask_camera": torch.ones(200, 200, 16, dtype=torch.bool),
            "ray_origins": torch.tensor([[0.9, 0.0, 1.8]], dtype=torch.float64),
        }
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


class SyntheticDataset(Dataset):
    """``n`` synthetic samples; the epoch of ``(index, epoch)`` changes the query draw."""

    def __init__(self, n: int, offset: int, eval_targets: bool) -> None:
        self.n, self.offset, self.eval_targets = n, offset, eval_targets
        self.seen: list[tuple[int, int]] = []

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, item: int | tuple[int, int]) -> QueryOccSample:
        index, epoch = unpack_index(item)
        self.seen.append((index, epoch))
        return _make_sample(self.offset + index, epoch, eval_targets=self.eval_targets)


class SyntheticDataModule(QueryOccDataModule):
    """In-memory train/val/test sets of synthetic samples (loader logic of the real base)."""

    def __init__(
        self,
        n_train: int = 6,
        n_val: int = 1,
        n_test: int = 3,
        batch_size: int = 2,
        eval_batch_size: int = 1,
        seed: int = 0,
    ) -> None:
        super().__init__(batch_size, eval_batch_size, num_workers=0, pin_memory=False, seed=seed)
        self.n_train, self.n_val, self.n_test = n_train, n_val, n_test
        self.image_size = (32, 64)  # of _make_sample's images (MixedDataModule checks it)

    def setup(self, stage: str | None = None) -> None:
        self.train_set = SyntheticDataset(self.n_train, 0, eval_targets=False)
        self.val_set = SyntheticDataset(self.n_val, 100, eval_targets=True)
        self.test_set = SyntheticDataset(self.n_test, 200, eval_targets=True)
        self.predict_set = SyntheticDataset(self.n_test, 200, eval_targets=False)


class UnreadableOnRankOne(SyntheticDataModule):
    """``SyntheticDataModule`` whose training samples cannot be read on global rank 1 (an
    :class:`~queryocc_pl.errors.InputFileMissingError` naming the file, as a dataset raises for
    a missing image); rank 0 reads its own: the error path of one rank under DDP."""

    def setup(self, stage: str | None = None) -> None:
        super().setup(stage)
        if self.trainer is not None and self.trainer.global_rank == 1:
            self.train_set = _UnreadableDataset(self.n_train, 0, eval_targets=False)


class _UnreadableDataset(SyntheticDataset):
    def __getitem__(self, item: int | tuple[int, int]) -> QueryOccSample:
        index, _ = unpack_index(item)
        raise InputFileMissingError(f"image file missing: /data/samples/CAM_FRONT/{index}.jpg")


class NonFiniteOnRankOne(QueryOccModule):
    """``QueryOccModule`` whose loss is non-finite on global rank 1 at step 0 only (the other
    rank's loss is finite): DDP must skip the step on every rank, or rank 0 waits forever in
    the gradient all-reduce."""

    def _loss(self, batch, scene):  # type: ignore[no-untyped-def]
        result = super()._loss(batch, scene)
        if self.global_rank == 1 and self.global_step == 0 and self.training:
            result = dataclasses.replace(result, finite=False)
        return result

    def on_train_end(self) -> None:
        print(f"rank {self.global_rank}: global_step {self.global_step}", flush=True)


class TrainingRecord(pl.Callback):
    """Records this rank's training, step by step: the tokens of each training batch, the loss
    that ``training_step`` returned (a step skipped for a non-finite loss returns an exact 0)
    and whether ``train/nonfinite_steps`` has been logged, plus the trainable parameters before
    the first step and after the last one.

    With ``dirpath`` (a subprocess run: torchrun, the console script) the record is also saved
    at the end of training, to ``dirpath/training_rank{R}.pt``: a dict of ``tokens``,
    ``losses``, ``nonfinite_logged``, ``initial`` and ``final`` (name -> tensor).
    """

    def __init__(self, dirpath: str | None = None) -> None:
        self.dirpath = dirpath
        self.tokens: list[list[str]] = []
        self.losses: list[float] = []
        self.nonfinite_logged: list[bool] = []
        self.initial: dict[str, torch.Tensor] = {}
        self.final: dict[str, torch.Tensor] = {}

    @staticmethod
    def _parameters(pl_module: pl.LightningModule) -> dict[str, torch.Tensor]:
        return {
            name: p.detach().clone() for name, p in pl_module.named_parameters() if p.requires_grad
        }

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.initial = self._parameters(pl_module)

    def on_train_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        self.tokens.append(list(batch.token))

    def on_train_batch_end(
        self,
        trainer: pl.Trainer,
        pl_module: pl.LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
    ) -> None:
        self.losses.append(float(outputs["loss"]))
        self.nonfinite_logged.append("train/nonfinite_steps" in trainer.callback_metrics)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.final = self._parameters(pl_module)
        if self.dirpath is not None:
            path = Path(self.dirpath) / f"training_rank{trainer.global_rank}.pt"
            path.parent.mkdir(parents=True, exist_ok=True)
            record = {
                "tokens": self.tokens,
                "losses": self.losses,
                "nonfinite_logged": self.nonfinite_logged,
                "initial": self.initial,
                "final": self.final,
            }
            torch.save(record, path)
