"""``OccupancyPictures``: every N steps, pictures of what the model sees and predicts.

Each picture is one strip of square panels (all BEV panels with ego x up, y left):

* training (``pictures/train``, every ``every_n_steps`` optimiser steps): predicted semantic top
  view | the sample's query targets (occupied queries by class) | PCA of the lifted BEV G |
  PCA of the processed BEV Z — the paper's figure 3;
* validation (``pictures/val``, first batch of every validation run): predicted top view | Occ3D
  GT top view inside ``mask_camera`` | PCA of G | PCA of Z.

Pictures go to every logger that takes images (``WandbLogger.log_image``, TensorBoard's
``add_image``); with any other logger (CSV) they are written as PNGs under
``<log_dir>/pictures/``. Only global rank 0 draws. The extra forward runs in eval mode under
``no_grad`` and restores the training mode, so drawing never changes the training itself.

DDP: ``trainer.log_dir`` is a broadcast from rank 0, a collective every rank must join. The PNG
folder is therefore asked for once in ``setup`` (which every rank runs), never while drawing on
rank 0 alone.
"""

from __future__ import annotations

import logging
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger

from queryocc_pl.data.batch import QueryOccBatch
from queryocc_pl.errors import ConfigError
from queryocc_pl.model.network import SceneEncoding
from queryocc_pl.viz import (
    pca_picture,
    query_targets_top_view,
    semantic_top_view,
    side_by_side,
    write_png,
)

log = logging.getLogger(__name__)


def log_picture(
    trainer: Trainer, key: str, picture: np.ndarray, step: int, png_dir: Path | None = None
) -> list[str]:
    """Send an ``(h, w, 3)`` uint8 picture to the trainer's loggers.

    Args:
        png_dir: the run folder PNGs go to (``<png_dir>/pictures/``) when no logger takes images.
            Without it ``trainer.log_dir`` is asked, a collective under DDP: pass it when only
            some ranks call this.

    Returns:
        Where it went: ``"wandb"``, ``"tensorboard"`` and/or the PNG path (loggers without
        image support, or no logger at all).
    """
    sent: list[str] = []
    for logger in trainer.loggers:
        if isinstance(logger, WandbLogger):
            logger.log_image(key=key, images=[picture], step=step)
            sent.append("wandb")
        elif isinstance(logger, TensorBoardLogger):
            logger.experiment.add_image(key, picture, global_step=step, dataformats="HWC")
            sent.append("tensorboard")
    if not sent:
        root = png_dir if png_dir is not None else picture_root(trainer)
        path = write_png(root / "pictures" / f"{key.replace('/', '_')}_step{step:07d}.png", picture)
        sent.append(str(path))
    return sent


def picture_root(trainer: Trainer) -> Path:
    """The run folder of PNG pictures; a broadcast under DDP, so every rank must call it."""
    return Path(trainer.log_dir or trainer.default_root_dir)


class OccupancyPictures(Callback):
    """BEV semantic top views (prediction vs targets / GT) and PCA of G and Z.

    Args:
        every_n_steps: draw a training picture every this many optimiser steps (0 = never).
        on_validation: draw the first validation batch of every validation run.
        panel_px: side of each square panel.
    """

    def __init__(
        self, every_n_steps: int = 500, on_validation: bool = True, panel_px: int = 200
    ) -> None:
        super().__init__()
        if every_n_steps < 0 or panel_px < 8:
            raise ConfigError(
                f"OccupancyPictures: every_n_steps must be >= 0 and panel_px >= 8, got "
                f"{every_n_steps} and {panel_px}"
            )
        self.every_n_steps = every_n_steps
        self.on_validation = on_validation
        self.panel_px = panel_px
        self.sent: list[tuple[str, int, list[str]]] = []  # (key, step, destinations), for tests
        self._png_dir: Path | None = None

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        self._png_dir = picture_root(trainer)  # every rank joins this broadcast

    def _draw(self, pl_module: LightningModule, batch: QueryOccBatch, with_gt: bool) -> np.ndarray:
        first, scene, pred = predict_first_sample(pl_module, batch)
        if with_gt:
            target = semantic_top_view(
                first.occ3d_semantics[0].cpu().numpy(), first.mask_camera[0].cpu().numpy()
            )
        else:
            target = query_targets_top_view(first.queries[0], first.occ[0], first.sem[0])
        panels = [
            semantic_top_view(pred),
            target,
            pca_picture(scene.lifted_bev[0]),
            pca_picture(scene.bev[0]),
        ]
        return side_by_side(panels, size_px=self.panel_px)

    def _emit(self, trainer: Trainer, key: str, picture: np.ndarray) -> None:
        step = int(trainer.global_step)
        sent = log_picture(trainer, key, picture, step, png_dir=self._png_dir)
        self.sent.append((key, step, sent))

    def on_train_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
    ) -> None:
        step = int(trainer.global_step)
        if not self.every_n_steps or step % self.every_n_steps or not trainer.is_global_zero:
            return
        if any(k == "pictures/train" and s == step for k, s, _ in self.sent):
            return  # gradient accumulation: several batches end on one optimiser step
        self._emit(trainer, "pictures/train", self._draw(pl_module, batch, with_gt=False))

    def on_validation_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        if (
            not self.on_validation
            or batch_idx != 0
            or dataloader_idx != 0
            or trainer.sanity_checking
            or not trainer.is_global_zero
            or not batch.has_eval_targets
        ):
            return
        self._emit(trainer, "pictures/val", self._draw(pl_module, batch, with_gt=True))


@torch.no_grad()
def predict_first_sample(
    pl_module: LightningModule, batch: QueryOccBatch
) -> tuple[QueryOccBatch, SceneEncoding, np.ndarray]:
    """The batch's first sample, its scene encoding and its predicted ``(200, 200, 16)`` Occ3D
    labels, computed in eval mode under ``no_grad`` with the training mode restored (what the
    picture and 3D callbacks show, without changing the training)."""
    was_training = pl_module.training
    pl_module.eval()
    try:
        first = _first_sample(batch)
        scene = pl_module.encode(first)
        pred = pl_module.predict_voxels(scene)[0].cpu().numpy()
    finally:
        pl_module.train(was_training)
    return first, scene, pred


def _first_sample(batch: QueryOccBatch) -> QueryOccBatch:
    """The batch cut to its first sample (pictures show one scene; decoding all costs more)."""
    changes: dict[str, Any] = {}
    for f in fields(batch):
        value = getattr(batch, f.name)
        if isinstance(value, torch.Tensor) or (isinstance(value, list) and value):
            changes[f.name] = value[:1]
    return replace(batch, **changes)
