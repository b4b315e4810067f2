"""``VolumeObject3D``: at validation, the predicted and ground-truth volumes as 3D objects in wandb.

On the first batch of every validation run (not the sanity check), global rank 0 predicts the
first sample (eval mode, ``no_grad``, the training mode restored) and logs, when a
``WandbLogger`` is among the trainer's loggers, two ``wandb.Object3D`` point clouds:

* ``volume/val_pred``: the predicted occupied voxels inside ``mask_camera``;
* ``volume/val_gt``: the Occ3D ground truth inside ``mask_camera``;

each voxel as its centre coloured in the Occ3D palette (``points`` ``(n, 6)``: x, y, z [m] in
the ego frame, r, g, b), with the ego vehicle as a box — what ``queryocc-viz`` shows as cubes.
Only the voxels with a face towards free space are sent (the inside of a wall cannot be seen),
at most ``max_points`` of them (a fixed random subset beyond that). Without a WandbLogger
nothing is computed.
"""

from __future__ import annotations

import logging
from typing import Any, Final

import numpy as np
from jaxtyping import Bool, Float32, UInt8
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.loggers import WandbLogger

from queryocc_pl.callbacks.pictures import predict_first_sample
from queryocc_pl.classes import OCC3D_CLASS_NAMES, OCC3D_FREE_ID
from queryocc_pl.errors import ConfigError
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID
from queryocc_pl.viz.palette import OCC3D_PALETTE
from queryocc_pl.viz.rig_view import ego_box_corners
from queryocc_pl.viz.volume_scene import FACE_DIRECTIONS, exposed_faces, masked_labels

log = logging.getLogger(__name__)

#: wandb draws boxes from 8 corners in this order (bottom face, then top face, each in a loop)
_WANDB_BOX_ORDER: Final[tuple[int, ...]] = (0, 1, 3, 2, 4, 5, 7, 6)
DEFAULT_MAX_POINTS: Final[int] = 200_000


def surface_voxel_points(
    labels: UInt8[np.ndarray, "x y z"],
    mask: Bool[np.ndarray, "x y z"] | None = None,
    max_points: int = DEFAULT_MAX_POINTS,
    seed: int = 0,
) -> Float32[np.ndarray, "p 6"]:
    """``(n, 6)`` x, y, z [m] and r, g, b of the visible occupied voxels' centres.

    A voxel is visible when one of its faces is towards a free voxel (or the grid's border);
    beyond ``max_points`` a fixed random subset (``seed``) is kept.
    """
    shown = masked_labels(labels, mask)
    visible = np.zeros(shown.shape, dtype=bool)
    for axis, sign in FACE_DIRECTIONS:
        visible |= exposed_faces(shown, axis, sign, cull="solid")
    index = np.argwhere(visible)
    if len(index) > max_points:
        keep = np.random.default_rng(seed).choice(len(index), size=max_points, replace=False)
        index = index[np.sort(keep)]
    lower = np.asarray(OCC3D_GRID.lower_m)
    centres = lower + (index + 0.5) * OCC3D_GRID.voxel_size_m
    colours = OCC3D_PALETTE[shown[index[:, 0], index[:, 1], index[:, 2]]]
    return np.concatenate([centres, colours], axis=1).astype(np.float32)


def ego_box() -> dict[str, Any]:
    """The ego vehicle as a wandb 3D box."""
    corners = ego_box_corners()[list(_WANDB_BOX_ORDER)]
    return {"corners": corners.tolist(), "label": "ego", "color": [90, 90, 90]}


class VolumeObject3D(Callback):
    """Predicted and ground-truth voxels of the first validation sample as ``wandb.Object3D``.

    Args:
        max_points: at most this many voxels per object.
        every_n_validations: log on every n-th validation run (1 = every one).
    """

    def __init__(self, max_points: int = DEFAULT_MAX_POINTS, every_n_validations: int = 1) -> None:
        super().__init__()
        if max_points < 1 or every_n_validations < 1:
            raise ConfigError(
                "VolumeObject3D: max_points and every_n_validations must be >= 1, got "
                f"{max_points} and {every_n_validations}"
            )
        self.max_points = max_points
        self.every_n_validations = every_n_validations
        self.sent: list[tuple[str, int, int]] = []  # (key, step, points), for tests
        self._validations = 0

    def on_validation_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if not trainer.sanity_checking:
            self._validations += 1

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
            batch_idx != 0
            or dataloader_idx != 0
            or trainer.sanity_checking
            or not trainer.is_global_zero
            or not getattr(batch, "has_eval_targets", False)
            or (self._validations - 1) % self.every_n_validations
        ):
            return
        loggers = [lg for lg in trainer.loggers if isinstance(lg, WandbLogger)]
        if not loggers:
            return
        import wandb

        first, _, pred = predict_first_sample(pl_module, batch)
        gt = first.occ3d_semantics[0].cpu().numpy()
        mask = first.mask_camera[0].cpu().numpy()
        step = int(trainer.global_step)
        box = ego_box()
        for name, labels in (("pred", pred), ("gt", gt)):
            points = surface_voxel_points(labels, mask, self.max_points)
            classes = np.unique(labels[mask & (labels != OCC3D_FREE_ID)])
            caption = f"{batch.token[0]}: {', '.join(OCC3D_CLASS_NAMES[c] for c in classes)}"
            scene = {"type": "lidar/beta", "points": points, "boxes": np.array([box])}
            key = f"volume/val_{name}"
            for logger in loggers:
                logger.log_metrics({key: wandb.Object3D(scene, caption=caption)}, step=step)
            self.sent.append((key, step, len(points)))
