"""``OccupancyPrediction``: what ``QueryOccModule.predict_step`` returns for one batch, read by
the prediction writer (:class:`queryocc_pl.callbacks.OccupancyPredictionWriter`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from jaxtyping import UInt8
from torch import Tensor


@dataclass
class OccupancyPrediction:
    """What :meth:`QueryOccModule.predict_step` returns for one batch (it writes nothing).

    Attributes:
        tokens: the sample tokens of the readable samples, in batch order.
        labels: ``(b, 200, 200, 16)`` uint8 Occ3D labels (17 = free) of those samples, on the
            CPU, indexed ``[x, y, z]`` (:data:`queryocc_pl.geometry.OCC3D_GRID`).
        bad_tokens: samples of the batch that could not be read (no labels).
        lidarseg, lidarseg_pseudo: with the lidar-segmentation keys in the batch, per sample the
            ``(lp,)`` uint8 trained ids of the model and of the pseudo-labels at the keyframe
            sweep's points, in file order (255 = none); else None.
    """

    tokens: list[str]
    labels: UInt8[Tensor, "b x y z"]
    bad_tokens: list[str] = field(default_factory=list)
    lidarseg: list[Tensor] | None = None
    lidarseg_pseudo: list[Tensor] | None = None
