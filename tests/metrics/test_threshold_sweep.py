"""The threshold sweep scores each threshold exactly as a separate evaluation at it would."""

from __future__ import annotations

import pytest
import torch

from queryocc_pl.classes import OCC3D_FREE_ID
from queryocc_pl.geometry import OCC3D_GRID
from queryocc_pl.metrics.occupancy_iou import OccupancyIoU
from queryocc_pl.metrics.rayiou import RayIoU
from queryocc_pl.metrics.threshold_sweep import (
    SWEEP_KEYS,
    ThresholdSweep,
    best_threshold,
    check_thresholds,
    format_sweep,
)

ROAD, CAR, MANMADE = 11, 4, 15


def _scene(seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    grid = torch.full(OCC3D_GRID.shape, OCC3D_FREE_ID, dtype=torch.uint8)
    grid[:, :, 0:2] = ROAD
    grid[150, :, :] = MANMADE
    for _ in range(30):
        x, y = (int(v) for v in torch.randint(60, 135, (2,), generator=gen))
        grid[x : x + 6, y : y + 4, 2:5] = CAR
    return grid


def test_the_sweep_equals_one_evaluation_per_threshold() -> None:
    gt = torch.stack([_scene(1), _scene(2)])
    gen = torch.Generator().manual_seed(0)
    occupied = gt != OCC3D_FREE_ID
    # a probability field that is right more often than not, and labels with some errors
    prob = torch.where(occupied, 0.75, 0.25) + 0.3 * (torch.rand(gt.shape, generator=gen) - 0.5)
    labels = torch.where(occupied, gt, torch.full_like(gt, ROAD))
    flip = torch.rand(gt.shape, generator=gen) < 0.1
    labels[flip] = MANMADE
    mask = torch.rand(gt.shape, generator=gen) < 0.9
    origins = [torch.tensor([[0.5, 0.0, 1.8]]), torch.tensor([[2.0, -1.0, 1.8], [-6.0, 2.0, 1.8]])]
    eval_classes = [c for c in range(17) if c not in (0, 10)]
    sweep = ThresholdSweep([0.6, 0.35, 0.8], "self_supervised", eval_classes)
    sweep.update(prob, labels, gt, mask, origins)
    rows = sweep.compute()
    assert [r["threshold"] for r in rows] == [0.35, 0.6, 0.8]  # sorted
    for row in rows:
        pred = torch.where(prob > row["threshold"], labels, torch.full_like(labels, OCC3D_FREE_ID))
        voxel, rays = OccupancyIoU(protocol="self_supervised"), RayIoU(eval_classes=eval_classes)
        voxel.update(pred, gt, mask)
        rays.update(pred, gt, origins)
        expected = {**voxel.compute(), **rays.compute()}
        for key in SWEEP_KEYS:
            assert row[key] == pytest.approx(float(expected[key]), abs=1e-12), (row, key)
    values = [r["RayIoU"] for r in rows]
    assert len(set(values)) == 3  # the thresholds do change the picture
    assert best_threshold(rows) == rows[values.index(max(values))]["threshold"]
    table = format_sweep(rows)
    assert "<- best RayIoU" in table
    assert table.count("\n") == 3
    # compute resets: a second epoch starts from nothing
    sweep.update(prob, labels, gt, mask, origins)
    assert sweep.compute() == rows


def test_best_threshold_prefers_the_lower_on_a_tie_and_skips_undefined() -> None:
    rows = [
        {"threshold": 0.3, "RayIoU": 0.2},
        {"threshold": 0.5, "RayIoU": 0.4},
        {"threshold": 0.7, "RayIoU": 0.4},
        {"threshold": 0.9, "RayIoU": None},
    ]
    assert best_threshold(rows) == 0.5
    assert best_threshold([{"threshold": 0.5, "RayIoU": None}]) is None


@pytest.mark.parametrize("bad", [[], [0.0, 0.5], [0.5, 1.0], [0.5, 0.5]])
def test_thresholds_must_be_distinct_probabilities(bad) -> None:
    with pytest.raises(ValueError, match="threshold_sweep: expected distinct"):
        check_thresholds(bad)
