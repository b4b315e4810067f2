"""The evaluation protocols of the Occ3D metrics: which classes each averages, which ground-truth
ids it leaves out, and RayIoU's distance thresholds (plain constants, importable without torch
or torchmetrics).

* ``"occ3d"``: voxels inside ``mask_camera``; mIoU = nanmean over classes 0..16.
* ``"self_supervised"`` (the paper's tables): voxels whose ground truth is ``others`` (0) or
  ``other_flat`` (12) are removed from the mask too; mIoU = mean over the 15 trained classes.
"""

from __future__ import annotations

from typing import Final, Literal, get_args

from queryocc_pl.classes import (
    OCC3D_EVAL_IDS,
    OCC3D_OTHER_FLAT_ID,
    OCC3D_OTHERS_ID,
    SELF_SUPERVISED_EVAL_IDS,
)

Protocol = Literal["occ3d", "self_supervised"]
PROTOCOLS: Final[tuple[str, ...]] = get_args(Protocol)
#: Occ3D ids averaged into mIoU by each protocol.
PROTOCOL_EVAL_IDS: Final[dict[str, tuple[int, ...]]] = {
    "occ3d": tuple(OCC3D_EVAL_IDS),
    "self_supervised": tuple(SELF_SUPERVISED_EVAL_IDS),
}
#: Ground-truth ids removed from the evaluation mask by each protocol.
PROTOCOL_IGNORED_GT_IDS: Final[dict[str, tuple[int, ...]]] = {
    "occ3d": (),
    "self_supervised": (OCC3D_OTHERS_ID, OCC3D_OTHER_FLAT_ID),
}
#: Distance thresholds of RayIoU, metres (a hit is a TP when |d_pred - d_gt| < tau).
RAYIOU_THRESHOLDS_M: Final[tuple[float, ...]] = (1.0, 2.0, 4.0)
