"""RayIoU (SparseOcc) as a torchmetrics ``Metric`` and its functional twin.

Rays are cast from each origin through the predicted and ground-truth grids (see
:mod:`queryocc_pl.metrics.rays`); rays whose ground-truth hit is free are dropped; for each
threshold tau in {1, 2, 4} m and class c a ray is a true positive when both hits are labelled c
and their distances differ by less than tau. Counts are summed over the whole set before the
division (``IoU = TP / (GT + PRED - TP)``), so the metric state is three integer count tensors
summed across processes, and merging states is exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

import torch
from jaxtyping import Float, Int, Integer
from torch import Tensor
from torchmetrics import Metric

from queryocc_pl.classes import (
    DYNAMIC_OCC3D_IDS,
    NUM_OCC3D_CLASSES,
    OCC3D_EVAL_IDS,
    OCC3D_FREE_ID,
)
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID, VoxelGrid
from queryocc_pl.metrics.protocols import RAYIOU_THRESHOLDS_M
from queryocc_pl.metrics.rays import cast_rays

#: Classes that carry an IoU: Occ3D ids 0..16 (free, 17, is counted but never scored).
NUM_SCORED_CLASSES: Final[int] = NUM_OCC3D_CLASSES - 1


def check_label_grids(name: str, labels: Tensor, grid: VoxelGrid = OCC3D_GRID) -> Tensor:
    """Validate a batch of Occ3D label grids and return it with a leading batch dim.

    Args:
        name: argument name used in error messages.
        labels: integer tensor (b, x, y, z) or (x, y, z) of Occ3D ids 0..17.

    Raises:
        ValueError: on a wrong shape, a non-integer dtype or a label outside 0..17.
    """
    if labels.ndim == 3:
        labels = labels[None]
    if labels.ndim != 4 or tuple(labels.shape[1:]) != tuple(grid.shape):
        raise ValueError(
            f"{name}: expected shape (b, {', '.join(map(str, grid.shape))}), "
            f"got {tuple(labels.shape)}"
        )
    if labels.is_floating_point() or labels.dtype == torch.bool or labels.is_complex():
        raise ValueError(f"{name}: expected an integer tensor of Occ3D ids, got {labels.dtype}")
    if labels.numel() > 0:
        low, high = int(labels.min()), int(labels.max())
        if low < 0 or high > OCC3D_FREE_ID:
            raise ValueError(
                f"{name}: Occ3D ids must lie in 0..{OCC3D_FREE_ID} (17 = free), "
                f"found values in [{low}, {high}]"
            )
    return labels


def _check_eval_classes(eval_classes: Sequence[int] | None) -> tuple[int, ...]:
    ids = tuple(OCC3D_EVAL_IDS) if eval_classes is None else tuple(int(c) for c in eval_classes)
    if not ids or any(c < 0 or c >= NUM_SCORED_CLASSES for c in ids) or len(set(ids)) != len(ids):
        raise ValueError(
            f"eval_classes: expected distinct Occ3D ids in 0..{NUM_SCORED_CLASSES - 1}, got {ids}"
        )
    return ids


def _rayiou_update(
    pred: Integer[Tensor, "b x y z"],
    gt: Integer[Tensor, "b x y z"],
    origins: Sequence[Float[Tensor, "_k 3"]],  # k differs between samples: not bound
    directions: Float[Tensor, "r 3"] | None = None,
    grid: VoxelGrid = OCC3D_GRID,
) -> tuple[Int[Tensor, " 18"], Int[Tensor, " 18"], Int[Tensor, "3 18"], Int[Tensor, " 3"]]:
    """Ray counts of a batch, int64 on the inputs' device.

    Returns ``(gt_count, pred_count, tp_count, tp_occupied)``: rays per GT / predicted hit
    label, semantic TPs per threshold and label, and class-agnostic TPs per threshold (both
    hits occupied, distance within tau) for the occupancy RayIoU.

    Args:
        pred, gt: (b, 200, 200, 16) Occ3D ids (17 = free), indexed ``[x, y, z]``.
        origins: b tensors (k_i, 3) of ray origins, metres, ego frame; any float dtype, the
            protocol promotes them to float64.
        directions: ray directions; None = the protocol's 14040 rays.
    """
    pred = check_label_grids("pred", pred, grid)
    gt = check_label_grids("gt", gt, grid)
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt: shapes differ, {tuple(pred.shape)} vs {tuple(gt.shape)}")
    if isinstance(origins, Tensor) and origins.ndim == 2:
        origins = [origins]
    if len(origins) != pred.shape[0]:
        raise ValueError(
            f"origins: expected one (k, 3) tensor per sample ({pred.shape[0]}), got {len(origins)}"
        )
    device = gt.device
    gt_count = torch.zeros(NUM_OCC3D_CLASSES, dtype=torch.int64, device=device)
    pred_count = torch.zeros_like(gt_count)
    tp_count = torch.zeros(len(RAYIOU_THRESHOLDS_M), NUM_OCC3D_CLASSES, dtype=torch.int64)
    tp_count = tp_count.to(device)
    tp_occupied = torch.zeros(len(RAYIOU_THRESHOLDS_M), dtype=torch.int64, device=device)
    for b, sample_origins in enumerate(origins):
        sample_origins = torch.as_tensor(sample_origins, device=device)
        if sample_origins.ndim != 2 or sample_origins.shape[-1] != 3:
            raise ValueError(
                f"origins[{b}]: expected shape (k, 3), got {tuple(sample_origins.shape)}"
            )
        if sample_origins.shape[0] == 0:
            continue
        labels = torch.stack((pred[b], gt[b].to(pred.dtype)))
        hit_label, hit_distance = cast_rays(labels, sample_origins, directions, grid, OCC3D_FREE_ID)
        pred_label, gt_label = hit_label.reshape(2, -1)
        pred_distance, gt_distance = hit_distance.reshape(2, -1)
        valid = gt_label != OCC3D_FREE_ID
        pred_label, gt_label = pred_label[valid], gt_label[valid]
        error_m = (pred_distance[valid] - gt_distance[valid]).abs()  # float32, as the reference
        gt_count += torch.bincount(gt_label, minlength=NUM_OCC3D_CLASSES)
        pred_count += torch.bincount(pred_label, minlength=NUM_OCC3D_CLASSES)
        same = pred_label == gt_label
        pred_occupied = pred_label != OCC3D_FREE_ID
        for j, tau in enumerate(RAYIOU_THRESHOLDS_M):
            close = error_m < tau
            tp_count[j] += torch.bincount(gt_label[same & close], minlength=NUM_OCC3D_CLASSES)
            tp_occupied[j] += (pred_occupied & close).sum()
    return gt_count, pred_count, tp_count, tp_occupied


def _rayiou_compute(
    gt_count: Tensor,
    pred_count: Tensor,
    tp_count: Tensor,
    tp_occupied: Tensor,
    eval_classes: Sequence[int] | None = None,
) -> dict[str, Tensor]:
    """RayIoU from summed counts; float64 results, NaN for a class with no ray at all.

    Besides the interface keys, ``RayIoU_dynamic`` (nanmean over the dynamic classes that are
    evaluated, then mean over thresholds) and ``RayIoU_geo`` (occupied vs free) are the paper's
    other two RayIoU columns.
    """
    eval_ids = _check_eval_classes(eval_classes)
    device = tp_count.device
    union = gt_count[None, :] + pred_count[None, :] - tp_count
    iou = tp_count.double() / union.double()  # 0 / 0 = NaN: the class never occurs
    per_class = iou[:, :NUM_SCORED_CLASSES]
    per_threshold = torch.nanmean(per_class[:, torch.tensor(eval_ids, device=device)], dim=1)
    result = {"RayIoU": per_threshold.mean()}
    for j, tau in enumerate(RAYIOU_THRESHOLDS_M):
        result[f"RayIoU@{tau:g}"] = per_threshold[j]
    dynamic = torch.tensor([c for c in DYNAMIC_OCC3D_IDS if c in eval_ids], device=device)
    result["RayIoU_dynamic"] = torch.nanmean(per_class[:, dynamic], dim=1).mean()
    gt_occupied = gt_count[:NUM_SCORED_CLASSES].sum()
    pred_occupied = pred_count[:NUM_SCORED_CLASSES].sum()
    geo = tp_occupied.double() / (gt_occupied + pred_occupied - tp_occupied).double()
    result["RayIoU_geo"] = geo.mean()
    result["per_class"] = per_class
    return result


def rayiou(
    pred: Integer[Tensor, "b x y z"],
    gt: Integer[Tensor, "b x y z"],
    origins: Sequence[Float[Tensor, "_k 3"]],  # k differs between samples: not bound
    eval_classes: Sequence[int] | None = None,
    directions: Float[Tensor, "r 3"] | None = None,
) -> dict[str, Tensor]:
    """RayIoU of a set of samples in one call (the functional twin of :class:`RayIoU`).

    Args:
        pred, gt: (b, 200, 200, 16) Occ3D ids (17 = free), indexed ``[x, y, z]``.
        origins: b tensors (k_i, 3) of ray origins, metres, ego frame (see
            :func:`queryocc_pl.metrics.ray_origins.rayiou_origins`); any float dtype, promoted
            to float64 as the reference protocol's, so float32 and float64 give equal results.
        eval_classes: Occ3D ids averaged by the nanmean; None = 0..16 (SparseOcc).
        directions: ray directions; None = the protocol's 14040 rays (others are for studies).

    Returns:
        ``RayIoU``, ``RayIoU@1``, ``RayIoU@2``, ``RayIoU@4`` (fractions, float64 scalars),
        ``RayIoU_dynamic``, ``RayIoU_geo`` (see :func:`_rayiou_compute`) and ``per_class``
        (3, 17): rows are the thresholds, columns Occ3D classes 0..16.
    """
    counts = _rayiou_update(pred, gt, origins, directions)
    return _rayiou_compute(*counts, eval_classes=eval_classes)


class RayIoU(Metric):
    """RayIoU accumulated over a dataset; exact under DDP (integer counts, summed).

    Args:
        eval_classes: Occ3D ids averaged by the nanmean; None = 0..16 (SparseOcc), the paper's
            self-supervised tables use ``classes.SELF_SUPERVISED_EVAL_IDS``.
        kwargs: passed to :class:`torchmetrics.Metric`.
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    gt_count: Tensor
    pred_count: Tensor
    tp_count: Tensor
    tp_occupied: Tensor

    def __init__(self, eval_classes: Sequence[int] | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.eval_classes = _check_eval_classes(eval_classes)
        zeros = torch.zeros(NUM_OCC3D_CLASSES, dtype=torch.int64)
        self.add_state("gt_count", zeros.clone(), dist_reduce_fx="sum")
        self.add_state("pred_count", zeros.clone(), dist_reduce_fx="sum")
        self.add_state(
            "tp_count",
            torch.zeros(len(RAYIOU_THRESHOLDS_M), NUM_OCC3D_CLASSES, dtype=torch.int64),
            dist_reduce_fx="sum",
        )
        self.add_state(
            "tp_occupied",
            torch.zeros(len(RAYIOU_THRESHOLDS_M), dtype=torch.int64),
            dist_reduce_fx="sum",
        )

    def update(self, pred: Tensor, gt: Tensor, origins: Sequence[Tensor]) -> None:
        """Add a batch: (b, 200, 200, 16) Occ3D ids and b origin tensors (k_i, 3) in metres."""
        gt_count, pred_count, tp_count, tp_occupied = _rayiou_update(pred, gt, origins)
        self.gt_count += gt_count.to(self.gt_count.device)
        self.pred_count += pred_count.to(self.pred_count.device)
        self.tp_count += tp_count.to(self.tp_count.device)
        self.tp_occupied += tp_occupied.to(self.tp_occupied.device)

    def compute(self) -> dict[str, Tensor]:
        """``RayIoU``, ``RayIoU@1/@2/@4``, ``RayIoU_dynamic``, ``RayIoU_geo``, ``per_class``."""
        return _rayiou_compute(
            self.gt_count, self.pred_count, self.tp_count, self.tp_occupied, self.eval_classes
        )
