"""Occupancy-threshold selection: the Occ3D metrics at several thresholds in one evaluation pass.

The network answers an occupancy probability per voxel centre; the voxel is occupied above
``occ_threshold``. That one number moves IoU_geo a lot (the demo: ~14 at 0.5, ~46 at 0.7 during
development), and the paper does not state its own. :class:`ThresholdSweep` keeps one
:class:`OccupancyIoU` and one :class:`RayIoU` per threshold, fed from the same probabilities and
semantic argmax (a sample is decoded once), and :func:`best_threshold` picks the threshold with
the highest RayIoU (the paper's main metric; ties: the lower threshold).
``queryocc-cli validate/test ... --model.init_args.threshold_sweep=[0.3,0.5,0.7]`` runs it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

import torch
from jaxtyping import Bool, Float, Integer
from torch import Tensor, nn

from queryocc_pl.classes import OCC3D_FREE_ID
from queryocc_pl.metrics.occupancy_iou import OccupancyIoU
from queryocc_pl.metrics.rayiou import RayIoU

#: metrics reported per threshold, in table order
SWEEP_KEYS: Final[tuple[str, ...]] = ("RayIoU", "mIoU", "IoU_geo", "RayIoU_geo", "mIoU_dynamic")
#: the metric the best threshold maximises
SWEEP_CRITERION: Final[str] = "RayIoU"


def check_thresholds(thresholds: Sequence[float]) -> list[float]:
    """The sweep's thresholds, sorted; raises unless each is in (0, 1) and they are distinct."""
    values = sorted(float(t) for t in thresholds)
    if not values or any(not 0.0 < t < 1.0 for t in values) or len(set(values)) != len(values):
        raise ValueError(
            f"threshold_sweep: expected distinct occupancy probabilities in (0, 1), got "
            f"{list(thresholds)}"
        )
    return values


def occupied_labels(
    occ_prob: Float[Tensor, "b x y z"], labels: Integer[Tensor, "b x y z"], threshold: float
) -> Integer[Tensor, "b x y z"]:
    """Occ3D ``labels`` where ``occ_prob`` exceeds ``threshold``, free (17) elsewhere."""
    return torch.where(occ_prob > threshold, labels, torch.full_like(labels, OCC3D_FREE_ID))


class ThresholdSweep(nn.Module):
    """One pair of Occ3D metrics per occupancy threshold.

    Args:
        thresholds: occupancy probabilities in (0, 1).
        protocol: :class:`OccupancyIoU`'s protocol.
        eval_classes: :class:`RayIoU`'s classes.
    """

    def __init__(
        self,
        thresholds: Sequence[float],
        protocol: str = "self_supervised",
        eval_classes: list[int] | None = None,
    ) -> None:
        super().__init__()
        self.thresholds = check_thresholds(thresholds)
        self.voxel = nn.ModuleList(OccupancyIoU(protocol=protocol) for _ in self.thresholds)
        self.rays = nn.ModuleList(RayIoU(eval_classes=eval_classes) for _ in self.thresholds)

    def update(
        self,
        occ_prob: Float[Tensor, "b x y z"],
        labels: Integer[Tensor, "b x y z"],
        gt: Integer[Tensor, "b x y z"],
        mask_camera: Bool[Tensor, "b x y z"],
        ray_origins: list[Tensor],
    ) -> None:
        """Score ``labels`` (Occ3D ids of the semantic argmax) where ``occ_prob`` exceeds each
        threshold, free elsewhere."""
        for threshold, voxel, rays in zip(self.thresholds, self.voxel, self.rays, strict=True):
            pred = occupied_labels(occ_prob, labels, threshold)
            voxel.update(pred, gt, mask_camera)
            rays.update(pred, gt, ray_origins)

    def compute(self) -> list[dict[str, float | None]]:
        """Per threshold ``{"threshold", RayIoU, mIoU, IoU_geo, RayIoU_geo, mIoU_dynamic}``
        (undefined = None); then the metrics are reset. Collective under DDP."""
        rows = []
        for threshold, voxel, rays in zip(self.thresholds, self.voxel, self.rays, strict=True):
            values: dict[str, Any] = {**voxel.compute(), **rays.compute()}
            row: dict[str, float | None] = {"threshold": threshold}
            for key in SWEEP_KEYS:
                number = float(values[key])
                row[key] = None if math.isnan(number) else number
            rows.append(row)
            voxel.reset()
            rays.reset()
        return rows


def best_threshold(rows: Sequence[dict[str, float | None]]) -> float | None:
    """The threshold of the highest defined RayIoU (the lowest one on a tie), or None."""
    scored = [r for r in rows if r.get(SWEEP_CRITERION) is not None]
    if not scored:
        return None
    best = max(scored, key=lambda r: (r[SWEEP_CRITERION], -float(r["threshold"])))  # type: ignore[operator]
    return float(best["threshold"])  # type: ignore[arg-type]


def format_sweep(rows: Sequence[dict[str, float | None]]) -> str:
    """The sweep as a table in percent (``-`` = undefined), the best threshold marked."""
    best = best_threshold(rows)
    header = f"{'threshold':>10}" + "".join(f"{key:>14}" for key in SWEEP_KEYS)
    lines = [header]
    for row in rows:
        cells = "".join(
            f"{'-' if row[key] is None else f'{100.0 * row[key]:.2f}':>14}"  # type: ignore[operator]
            for key in SWEEP_KEYS
        )
        mark = "  <- best " + SWEEP_CRITERION if row["threshold"] == best else ""
        lines.append(f"{row['threshold']:>10.2f}{cells}{mark}")
    return "\n".join(lines)
