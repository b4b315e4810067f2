"""The lidar-segmentation metric against torchmetrics' classification metrics and a plain loop."""

from __future__ import annotations

import math

import pytest
import torch
from torchmetrics.classification import (
    MulticlassAccuracy,
    MulticlassF1Score,
    MulticlassJaccardIndex,
    MulticlassRecall,
)

from queryocc_pl.classes import NUM_TRAIN_CLASSES, TRAIN_CLASS_NAMES
from queryocc_pl.metrics.lidarseg import (
    LidarSegMetrics,
    format_lidarseg,
    ids_from_uint8,
    ids_to_uint8,
    lidarseg_scores,
)

C = NUM_TRAIN_CLASSES


def _points(seed: int, n: int = 5000, missing: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Skewed labels with 10 % ignored, predictions right 60 % of the time, ``missing`` none."""
    g = torch.Generator().manual_seed(seed)
    weights = torch.linspace(1.0, 8.0, C)
    weights[3] = 0.0  # a class that never occurs in the ground truth (but may be predicted)
    target = torch.multinomial(weights, n, replacement=True, generator=g)
    target[torch.rand(n, generator=g) < 0.1] = -1
    pred = torch.where(
        torch.rand(n, generator=g) < 0.6,
        target.clamp(min=0),
        torch.randint(0, C, (n,), generator=g),
    )
    pred[torch.rand(n, generator=g) < missing] = -1
    return pred, target


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scores_match_torchmetrics_when_every_point_is_predicted(seed: int) -> None:
    pred, target = _points(seed)
    metric = LidarSegMetrics()
    for chunk in torch.arange(len(pred)).chunk(7):  # several updates == one
        metric.update(pred[chunk], target[chunk])
    scores = metric.compute()

    keep = target >= 0
    args = {"num_classes": C}
    per_class = MulticlassJaccardIndex(**args, average="none")(pred[keep], target[keep])
    present = torch.zeros(C, dtype=torch.bool)
    present[target[keep].unique()] = True
    present[pred[keep].unique()] = True
    ours = torch.tensor(
        [math.nan if (v := scores["per_class_IoU"][n]) is None else v for n in TRAIN_CLASS_NAMES]
    )
    torch.testing.assert_close(ours[present], per_class[present], atol=1e-6, rtol=0)
    assert ours[~present].isnan().all()  # neither present nor predicted: undefined
    assert scores["IoU"] == pytest.approx(float(per_class[present].mean()), abs=1e-6)
    weighted = {"average": "weighted"}
    f1 = MulticlassF1Score(**args, **weighted)(pred[keep], target[keep])
    recall = MulticlassRecall(**args, **weighted)(pred[keep], target[keep])
    accuracy = MulticlassAccuracy(**args, average="micro")(pred[keep], target[keep])
    assert scores["F1"] == pytest.approx(float(f1), abs=1e-6)
    assert scores["recall"] == pytest.approx(float(recall), abs=1e-6)
    assert scores["accuracy"] == pytest.approx(float(accuracy), abs=1e-6)
    assert scores["recall"] == pytest.approx(scores["accuracy"], abs=1e-9)  # as in the paper
    assert scores["coverage"] == 1.0
    assert scores["num_points"] == int(keep.sum())
    assert scores["per_class_IoU"][TRAIN_CLASS_NAMES[3]] == 0.0  # predicted, never present


def _loop_reference(pred: list[int], target: list[int]) -> dict[str, object]:
    """Per-point counting, straight from the definitions (no prediction = a miss)."""
    tp, fp, fn, support = ([0] * C for _ in range(4))
    for p, t in zip(pred, target, strict=True):
        if not 0 <= t < C:
            continue
        support[t] += 1
        if p == t:
            tp[t] += 1
        else:
            fn[t] += 1
            if 0 <= p < C:
                fp[p] += 1
    n = sum(support)
    iou = [tp[c] / (tp[c] + fp[c] + fn[c]) if tp[c] + fp[c] + fn[c] else None for c in range(C)]
    f1 = [2 * tp[c] / (2 * tp[c] + fp[c] + fn[c]) if support[c] else 0.0 for c in range(C)]
    defined = [v for v in iou if v is not None]
    covered = sum(1 for p, t in zip(pred, target, strict=True) if 0 <= t < C and 0 <= p < C)
    return {
        "IoU": sum(defined) / len(defined),
        "F1": sum(support[c] / n * f1[c] for c in range(C)),
        "accuracy": sum(tp) / n,
        "coverage": covered / n,
        "per_class": iou,
    }


def test_points_without_prediction_are_misses_as_in_a_plain_loop() -> None:
    pred, target = _points(5, n=3000, missing=0.3)
    metric = LidarSegMetrics()
    metric.update(pred, target)
    scores = metric.compute()
    ref = _loop_reference(pred.tolist(), target.tolist())
    for key in ("IoU", "F1", "accuracy", "coverage"):
        assert scores[key] == pytest.approx(ref[key], abs=1e-9), key
    assert scores["recall"] == pytest.approx(ref["accuracy"], abs=1e-9)
    assert 0.6 < scores["coverage"] < 0.8
    for name, value in zip(TRAIN_CLASS_NAMES, ref["per_class"], strict=True):
        assert scores["per_class_IoU"][name] == (
            None if value is None else pytest.approx(value, abs=1e-9)
        )
    confusion = torch.tensor(scores["confusion"])
    assert confusion.shape == (C, C + 1)
    assert int(confusion[:, C].sum()) == int(((pred < 0) & (target >= 0)).sum())


def test_empty_set_is_undefined_not_zero() -> None:
    scores = lidarseg_scores(torch.zeros(C, C + 1, dtype=torch.long))
    assert scores["IoU"] is None
    assert scores["accuracy"] is None
    assert scores["num_points"] == 0
    assert "-" in format_lidarseg({"model": scores})


def test_saved_form_round_trips() -> None:
    ids = torch.tensor([-1, 0, 14, 7, -1])
    saved = ids_to_uint8(ids)
    assert saved.dtype == torch.uint8
    assert saved.tolist() == [255, 0, 14, 7, 255]
    assert ids_from_uint8(saved).tolist() == ids.tolist()
