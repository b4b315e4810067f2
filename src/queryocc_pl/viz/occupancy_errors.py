"""Prediction against ground truth, voxel by voxel: what the overlaid 3D view colours.

Every voxel that is occupied in the prediction or in the ground truth (inside the evaluated mask)
falls in exactly one category:

* ``correct``: both occupied with the same class (drawn in that class's palette colour);
* ``wrong_class``: both occupied, classes differ;
* ``false_positive``: predicted occupied, free in the ground truth;
* ``false_negative``: occupied in the ground truth, predicted free.

The error colours are chosen far from every colour of :data:`~queryocc_pl.viz.OCC3D_PALETTE`
(each at least :data:`MIN_PALETTE_DISTANCE` away in RGB), so an error never reads as a class.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from jaxtyping import Bool, Integer, UInt8

from queryocc_pl.classes import OCC3D_FREE_ID
from queryocc_pl.viz.volume_scene import masked_labels

#: error category -> (display name, RGB colour, opacity)
ERROR_STYLES: Final[dict[str, tuple[str, tuple[int, int, int], float]]] = {
    "wrong_class": ("wrong class", (15, 240, 120), 1.0),
    "false_positive": ("false positive (pred occupied, GT free)", (255, 60, 120), 1.0),
    "false_negative": ("false negative (GT occupied, pred free)", (0, 0, 210), 0.45),
}
ERROR_KINDS: Final[tuple[str, ...]] = tuple(ERROR_STYLES)
#: smallest RGB distance between an error colour and any palette colour
MIN_PALETTE_DISTANCE: Final[float] = 80.0


def compare_labels(
    pred: Integer[np.ndarray, "x y z"],
    gt: Integer[np.ndarray, "x y z"],
    mask: Bool[np.ndarray, "x y z"] | None = None,
) -> tuple[UInt8[np.ndarray, "x y z"], UInt8[np.ndarray, "x y z"]]:
    """Split the occupied voxels of ``pred`` and ``gt`` into correct ones and errors.

    Args:
        pred, gt: Occ3D ids, 17 = free, on the same grid.
        mask: the evaluated voxels (e.g. ``mask_camera``); outside it nothing is drawn.

    Returns:
        ``correct``: the class id where both agree, 17 elsewhere; ``errors``: the index into
        :data:`ERROR_KINDS` of each wrong voxel, 17 elsewhere (both meshable as labels).
    """
    if pred.shape != gt.shape:
        raise ValueError(f"compare_labels: pred shape {pred.shape} != gt shape {gt.shape}")
    pred = masked_labels(pred, mask)
    gt = masked_labels(gt, mask)
    pred_occ = pred != OCC3D_FREE_ID
    gt_occ = gt != OCC3D_FREE_ID
    same = pred_occ & gt_occ & (pred == gt)
    correct = np.where(same, pred, OCC3D_FREE_ID).astype(np.uint8)
    errors = np.full(pred.shape, OCC3D_FREE_ID, dtype=np.uint8)
    errors[pred_occ & gt_occ & ~same] = ERROR_KINDS.index("wrong_class")
    errors[pred_occ & ~gt_occ] = ERROR_KINDS.index("false_positive")
    errors[~pred_occ & gt_occ] = ERROR_KINDS.index("false_negative")
    return correct, errors


def error_counts(errors: UInt8[np.ndarray, "x y z"]) -> dict[str, int]:
    """Voxels per error category of :func:`compare_labels`' ``errors``."""
    counts = np.bincount(errors.reshape(-1), minlength=OCC3D_FREE_ID + 1)
    return {kind: int(counts[i]) for i, kind in enumerate(ERROR_KINDS)}
