"""Lidar-segmentation metrics (supplement "Lidar segmentation") as a torchmetrics ``Metric``.

The model is queried at the keyframe's lidar points (t = 0) and its semantic argmax compared with
the nuScenes-lidarseg labels mapped to the 15 trained classes; the pseudo-labels projected onto
the same points (the lidar source's projection, :mod:`queryocc_pl.supervision.lidar_source`) are
scored the same way. Points whose label is not one of the 15 classes (noise, others, other flat,
the ego vehicle) are left out.

State: one int64 ``15 x 16`` confusion matrix (rows = ground truth, columns = prediction), summed
over every point of the set and across processes; the 16th column counts points *without* a
prediction (a pseudo-label source that labels only what a camera sees; the model always predicts).
Such points are misses: they add to their class's false negatives and lower recall and accuracy,
so a source is not rewarded for abstaining. From the totals:

* ``IoU`` = the mean over classes of ``TP / (TP + FP + FN)`` (classes with no point and no
  prediction are undefined and left out of the mean), ``per_class_IoU`` each;
* ``recall`` and ``F1`` = the support-weighted means of the per-class recall and F1 (sklearn's
  ``average="weighted"``); the weighted recall equals the accuracy, as in the paper's table
  (Rec. = Acc. in both of its rows, 45.0 / 45.0 and 64.5 / 64.5);
* ``accuracy`` = correct points / evaluated points;
* ``coverage`` = points with a prediction / evaluated points; ``num_points``; the confusion matrix.
"""

from __future__ import annotations

from typing import Any, Final

import torch
from jaxtyping import Int, Integer
from torch import Tensor
from torchmetrics import Metric

from queryocc_pl.classes import NUM_TRAIN_CLASSES, TRAIN_CLASS_NAMES

#: The scalars of :func:`lidarseg_scores` (fractions in [0, 1]; None where undefined).
LIDARSEG_KEYS: Final[tuple[str, ...]] = ("IoU", "recall", "F1", "accuracy", "coverage")


def lidarseg_confusion(
    pred: Integer[Tensor, " p"], target: Integer[Tensor, " p"], num_classes: int = NUM_TRAIN_CLASSES
) -> Int[Tensor, "n_classes cols"]:
    """``(c, c + 1)`` int64 counts ``[target, pred]`` of one set of points.

    Args:
        pred: predicted class ``0..c-1``, or any other value (e.g. -1) for "no prediction".
        target: ground-truth class ``0..c-1``; other values (-1) are left out.
    """
    if pred.shape != target.shape:
        raise ValueError(
            f"lidarseg: pred {tuple(pred.shape)} and target {tuple(target.shape)} differ"
        )
    pred = pred.long()
    target = target.long()
    keep = (target >= 0) & (target < num_classes)
    columns = torch.where((pred >= 0) & (pred < num_classes), pred, num_classes)
    index = target[keep] * (num_classes + 1) + columns[keep]
    counts = torch.bincount(index, minlength=num_classes * (num_classes + 1))
    return counts.reshape(num_classes, num_classes + 1)


def _ratio(num: Tensor, den: Tensor) -> Tensor:
    return torch.where(den > 0, num / den.clamp(min=1), torch.full_like(num, float("nan")))


def _scalar(value: Tensor) -> float | None:
    value = float(value)
    return None if value != value else value


def lidarseg_scores(confusion: Int[Tensor, "n_classes cols"]) -> dict[str, Any]:
    """The scores of the module docstring from a ``(c, c + 1)`` confusion matrix.

    Returns:
        ``IoU``, ``recall``, ``F1``, ``accuracy``, ``coverage`` (float or None), ``num_points``
        (int), ``per_class_IoU`` (class name -> float or None) and ``confusion`` (nested lists,
        rows = ground truth, the last column = no prediction).
    """
    counts = confusion.double()
    c = counts.shape[0]
    tp = counts.diagonal()
    support = counts.sum(dim=1)  # points of each class (all of them, predicted or not)
    predicted = counts[:, :c].sum(dim=0)  # points predicted as each class
    fp = predicted - tp
    fn = support - tp
    iou = _ratio(tp, tp + fp + fn)
    recall = _ratio(tp, support)
    f1 = _ratio(2 * tp, 2 * tp + fp + fn)
    total = support.sum()
    weights = support / total.clamp(min=1)
    defined = ~iou.isnan()
    scores: dict[str, Any] = {
        "IoU": _scalar(iou[defined].mean()) if bool(defined.any()) else None,
        "recall": _scalar((weights * recall.nan_to_num()).sum()) if total > 0 else None,
        "F1": _scalar((weights * f1.nan_to_num()).sum()) if total > 0 else None,
        "accuracy": _scalar(tp.sum() / total) if total > 0 else None,
        "coverage": _scalar(counts[:, :c].sum() / total) if total > 0 else None,
        "num_points": int(total),
        "per_class_IoU": {
            name: _scalar(value) for name, value in zip(TRAIN_CLASS_NAMES[:c], iou, strict=True)
        },
        "confusion": confusion.long().tolist(),
    }
    return scores


class LidarSegMetrics(Metric):
    """Lidar-segmentation scores over a set of keyframes (see the module docstring).

    ``update(pred, target)`` takes one or more points' predicted and ground-truth trained ids
    (``-1`` in ``pred`` = no prediction, in ``target`` = not evaluated); ``compute()`` returns
    :func:`lidarseg_scores` of the totals (synchronised across processes).
    """

    full_state_update = False
    higher_is_better = True

    def __init__(self, num_classes: int = NUM_TRAIN_CLASSES, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.num_classes = num_classes
        self.add_state(
            "confusion",
            default=torch.zeros(num_classes, num_classes + 1, dtype=torch.long),
            dist_reduce_fx="sum",
        )

    def update(self, pred: Integer[Tensor, " p"], target: Integer[Tensor, " p"]) -> None:
        self.confusion += lidarseg_confusion(
            pred.to(self.confusion.device), target.to(self.confusion.device), self.num_classes
        )

    def compute(self) -> dict[str, Any]:
        return lidarseg_scores(self.confusion)


#: The id of "no prediction" in a saved per-point uint8 array (``ids_to_uint8``).
NO_PREDICTION_UINT8: Final[int] = 255


def ids_to_uint8(ids: Integer[Tensor, " p"]) -> Tensor:
    """``(p,)`` trained ids (-1 = none) as uint8 on the CPU, 255 = none (the saved form)."""
    ids = ids.detach().long().cpu()
    return torch.where(ids >= 0, ids, NO_PREDICTION_UINT8).to(torch.uint8)


def ids_from_uint8(ids: Integer[Tensor, " p"]) -> Tensor:
    """The inverse of :func:`ids_to_uint8`: int64 trained ids, -1 = none."""
    ids = ids.long()
    return torch.where(ids == NO_PREDICTION_UINT8, -1, ids)


def _percent(value: float | None) -> str:
    return "    -" if value is None else f"{100 * value:5.1f}"


def format_lidarseg(scores_by_source: dict[str, dict[str, Any]]) -> str:
    """A text table of :func:`lidarseg_scores` per source (columns: the scalars, then per-class
    IoU), percent; ``-`` where undefined."""
    names = list(scores_by_source)
    width = max(14, *(len(n) for n in names))
    head = f"{'':<{width}} " + " ".join(f"{k:>8}" for k in (*LIDARSEG_KEYS, "points"))
    lines = [head]
    for name, scores in scores_by_source.items():
        cells = [f"{_percent(scores[k]):>8}" for k in LIDARSEG_KEYS]
        lines.append(f"{name:<{width}} " + " ".join(cells) + f" {scores['num_points']:>8}")
    lines.append("")
    lines.append(f"{'per-class IoU':<22}" + " ".join(f"{n:>{width}}" for n in names))
    for cls in TRAIN_CLASS_NAMES:
        cells = [
            f"{_percent(s['per_class_IoU'].get(cls)):>{width}}" for s in scores_by_source.values()
        ]
        lines.append(f"{cls:<22}" + " ".join(cells))
    return "\n".join(lines)
