"""Occ3D voxel IoU / mIoU as a torchmetrics ``Metric`` and its functional twin.

The state is one int64 18 x 18 confusion matrix (rows = ground truth, columns = prediction)
over every evaluated voxel of the set, summed across processes; IoUs are computed once from the
totals (``IoU_c = TP / (TP + FP + FN)``), never averaged over samples.

Protocols:

* ``"occ3d"``: voxels inside ``mask_camera``; mIoU = nanmean over classes 0..16.
* ``"self_supervised"`` (the paper's tables): voxels whose ground truth is ``others`` (0) or
  ``other_flat`` (12) are removed from the mask too; mIoU = mean over the 15 trained classes.

Both report ``mIoU_dynamic`` (the 8 dynamic classes) and ``IoU_geo`` (occupied vs free).
"""

from __future__ import annotations

from typing import Any

import torch
from jaxtyping import Bool, Int, Integer
from torch import Tensor
from torchmetrics import Metric

from queryocc_pl.classes import (
    DYNAMIC_OCC3D_IDS,
    NUM_OCC3D_CLASSES,
    OCC3D_FREE_ID,
)
from queryocc_pl.metrics.protocols import (
    PROTOCOL_EVAL_IDS,
    PROTOCOL_IGNORED_GT_IDS,
    PROTOCOLS,
    Protocol,
)
from queryocc_pl.metrics.rayiou import check_label_grids


def _check_protocol(protocol: str) -> str:
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
    return protocol


def _occupancy_update(
    pred: Integer[Tensor, "b x y z"],
    gt: Integer[Tensor, "b x y z"],
    mask_camera: Bool[Tensor, "b x y z"],
    protocol: Protocol = "occ3d",
) -> Int[Tensor, "18 18"]:
    """Confusion matrix ``[gt, pred]`` (int64) of the evaluated voxels of a batch."""
    _check_protocol(protocol)
    pred = check_label_grids("pred", pred)
    gt = check_label_grids("gt", gt)
    if mask_camera.ndim == 3:
        mask_camera = mask_camera[None]
    if pred.shape != gt.shape or mask_camera.shape != gt.shape:
        raise ValueError(
            f"pred, gt, mask_camera: expected equal shapes, got {tuple(pred.shape)}, "
            f"{tuple(gt.shape)}, {tuple(mask_camera.shape)}"
        )
    valid = mask_camera.to(device=gt.device, dtype=torch.bool)
    for ignored in PROTOCOL_IGNORED_GT_IDS[protocol]:
        valid = valid & (gt != ignored)
    index = gt[valid].long() * NUM_OCC3D_CLASSES + pred.to(gt.device)[valid].long()
    counts = torch.bincount(index, minlength=NUM_OCC3D_CLASSES * NUM_OCC3D_CLASSES)
    return counts.reshape(NUM_OCC3D_CLASSES, NUM_OCC3D_CLASSES)


def _occupancy_compute(confusion: Tensor, protocol: Protocol = "occ3d") -> dict[str, Tensor]:
    """mIoU, mIoU_dynamic, IoU_geo (float64 fractions) and per_class (18,) from the totals.

    ``per_class`` holds every Occ3D class (index 17 = free); it is NaN for a class that never
    occurs in ground truth nor prediction, and for classes the protocol does not evaluate.
    """
    _check_protocol(protocol)
    confusion = confusion.to(torch.int64)
    tp = confusion.diagonal()
    fp = confusion.sum(dim=0) - tp
    fn = confusion.sum(dim=1) - tp
    per_class = tp.double() / (tp + fp + fn).double()
    eval_ids = PROTOCOL_EVAL_IDS[protocol]
    not_evaluated = [c for c in range(OCC3D_FREE_ID) if c not in eval_ids]
    per_class[not_evaluated] = torch.nan
    device = confusion.device
    dynamic = torch.tensor(DYNAMIC_OCC3D_IDS, device=device)
    occupied = slice(0, OCC3D_FREE_ID)
    geo_tp = confusion[occupied, occupied].sum()
    geo_fn = confusion[occupied, OCC3D_FREE_ID].sum()
    geo_fp = confusion[OCC3D_FREE_ID, occupied].sum()
    return {
        "mIoU": torch.nanmean(per_class[torch.tensor(eval_ids, device=device)]),
        "mIoU_dynamic": torch.nanmean(per_class[dynamic]),
        "IoU_geo": geo_tp.double() / (geo_tp + geo_fp + geo_fn).double(),
        "per_class": per_class,
    }


def occupancy_iou(
    pred: Integer[Tensor, "b x y z"],
    gt: Integer[Tensor, "b x y z"],
    mask_camera: Bool[Tensor, "b x y z"],
    protocol: Protocol = "occ3d",
) -> dict[str, Tensor]:
    """Voxel IoU of a set of samples in one call (the functional twin of :class:`OccupancyIoU`).

    Args:
        pred, gt: (b, 200, 200, 16) Occ3D ids (17 = free).
        mask_camera: (b, 200, 200, 16) bool, voxels visible in the cameras.
        protocol: ``"occ3d"`` or ``"self_supervised"`` (see the module docstring).

    Returns:
        ``mIoU``, ``mIoU_dynamic``, ``IoU_geo`` (float64 fractions) and ``per_class`` (18,).
    """
    return _occupancy_compute(_occupancy_update(pred, gt, mask_camera, protocol), protocol)


class OccupancyIoU(Metric):
    """Occ3D voxel mIoU over a dataset from one summed confusion matrix (exact under DDP).

    Args:
        protocol: ``"occ3d"`` (classes 0..16 inside ``mask_camera``) or ``"self_supervised"``
            (15 classes; ground-truth others / other_flat voxels removed from the mask).
        kwargs: passed to :class:`torchmetrics.Metric`.
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    confusion: Tensor

    def __init__(self, protocol: Protocol = "occ3d", **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.protocol: Protocol = _check_protocol(protocol)  # type: ignore[assignment]
        self.add_state(
            "confusion",
            torch.zeros(NUM_OCC3D_CLASSES, NUM_OCC3D_CLASSES, dtype=torch.int64),
            dist_reduce_fx="sum",
        )

    def update(self, pred: Tensor, gt: Tensor, mask_camera: Tensor) -> None:
        """Add a batch of (b, 200, 200, 16) predictions, ground truth and camera masks."""
        confusion = _occupancy_update(pred, gt, mask_camera, self.protocol)
        self.confusion += confusion.to(self.confusion.device)

    def compute(self) -> dict[str, Tensor]:
        """``mIoU``, ``mIoU_dynamic``, ``IoU_geo`` and ``per_class`` (18,)."""
        return _occupancy_compute(self.confusion, self.protocol)
