"""RayIoU counts and scores against the independent NumPy reference, and DDP-style merging."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rayiou_reference import ref_ray_directions, ref_rayiou, ref_rayiou_counts

from queryocc_pl.classes import SELF_SUPERVISED_EVAL_IDS
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID
from queryocc_pl.metrics.rayiou import RayIoU, _rayiou_compute, _rayiou_update, rayiou

FREE, ROAD, MANMADE, CAR = 17, 11, 15, 4
ORIGIN = torch.tensor([[0.98, 0.0, 1.84]], dtype=torch.float64)


def _make_street(wall_x: int = 150) -> torch.Tensor:
    """Road at iz = 0, a full-height manmade wall across the grid at ix = wall_x."""
    grid = torch.full(OCC3D_GRID.shape, FREE, dtype=torch.uint8)
    grid[:, :, 0] = ROAD
    grid[wall_x, :, :] = MANMADE
    return grid


def _make_random_scene(seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    grid = torch.full(OCC3D_GRID.shape, FREE, dtype=torch.uint8)
    grid[:, :, 0:2] = ROAD
    for _ in range(40):
        x, y = (int(v) for v in torch.randint(60, 135, (2,), generator=gen))
        label = int(torch.randint(0, 17, (1,), generator=gen))
        grid[x : x + 6, y : y + 4, 2 : 2 + int(torch.randint(1, 8, (1,), generator=gen))] = label
    return grid


def _perturb(grid: torch.Tensor, seed: int) -> torch.Tensor:
    """Shift everything by one voxel along x and relabel a random tenth of the occupied voxels."""
    gen = torch.Generator().manual_seed(seed)
    pred = torch.roll(grid, shifts=1, dims=0)
    flip = (torch.rand(grid.shape, generator=gen) < 0.1) & (pred != FREE)
    pred[flip] = torch.randint(0, 17, (int(flip.sum()),), generator=gen).to(torch.uint8)
    return pred


def _subset_directions(step: int, azimuth_deg: tuple[int, int] = (0, 360)) -> np.ndarray:
    rays = ref_ray_directions().reshape(39, 360, 3)[:, azimuth_deg[0] : azimuth_deg[1] : step]
    return rays.reshape(-1, 3)


def _assert_counts_equal_reference(pred, gt, origins, directions) -> tuple:
    counts = _rayiou_update(
        torch.stack(pred), torch.stack(gt), origins, directions=torch.from_numpy(directions)
    )
    ref = ref_rayiou_counts(
        [p.numpy() for p in pred], [g.numpy() for g in gt], [o.numpy() for o in origins], directions
    )
    gt_count, pred_count, tp_count, _ = (c.numpy() for c in counts)
    np.testing.assert_array_equal(gt_count, ref[0])
    np.testing.assert_array_equal(pred_count, ref[1])
    np.testing.assert_array_equal(tp_count, ref[2])
    return counts, ref


def test_perfect_prediction_scores_one_and_absent_classes_are_nan():
    gt = _make_street()[None]
    result = rayiou(gt.clone(), gt, [ORIGIN])
    assert float(result["RayIoU"]) == 1.0
    for tau in (1, 2, 4):
        assert float(result[f"RayIoU@{tau}"]) == 1.0
    per_class = result["per_class"]
    assert per_class.shape == (3, 17)
    assert torch.all(per_class[:, [ROAD, MANMADE]] == 1.0)
    others = [c for c in range(17) if c not in (ROAD, MANMADE)]
    assert torch.isnan(per_class[:, others]).all()
    assert float(result["RayIoU_geo"]) == 1.0


def test_empty_prediction_scores_zero():
    gt = _make_street()[None]
    pred = torch.full_like(gt, FREE)
    gt_count, pred_count, tp_count, tp_occupied = _rayiou_update(pred, gt, [ORIGIN])
    valid_rays = int(gt_count.sum())
    # GT-free rays (upwards, out through the top) are dropped; the rest see road or wall.
    assert valid_rays == int(gt_count[ROAD] + gt_count[MANMADE])
    assert 0 < valid_rays < 14040
    assert int(pred_count[FREE]) == valid_rays
    assert int(tp_count.sum()) == 0
    assert int(tp_occupied.sum()) == 0
    result = _rayiou_compute(gt_count, pred_count, tp_count, tp_occupied)
    assert float(result["RayIoU"]) == 0.0
    assert float(result["RayIoU_geo"]) == 0.0
    assert torch.all(result["per_class"][:, [ROAD, MANMADE]] == 0.0)


def test_prediction_one_voxel_too_near_matches_reference():
    gt = _make_street(wall_x=150)
    pred = _make_street(wall_x=149)
    directions = _subset_directions(step=3, azimuth_deg=(0, 31))
    counts, _ = _assert_counts_equal_reference([pred], [gt], [ORIGIN], directions)
    gt_count, pred_count, tp_count, _ = counts
    # Every ray that sees the GT wall sees the predicted wall 0.4 m / cos(angle) nearer, always
    # less than 2 m away: all of them are TPs at 2 m and 4 m.
    assert int(gt_count[MANMADE]) > 0
    assert int(tp_count[1, MANMADE]) == int(tp_count[2, MANMADE]) == int(gt_count[MANMADE])
    # Road hits seen by both are at the same distance; the nearer wall steals the GT road rays
    # that land just in front of the GT wall, one for one.
    assert torch.all(tp_count[:, ROAD] == pred_count[ROAD])
    stolen = int(gt_count[ROAD] - pred_count[ROAD])
    assert stolen > 0
    assert int(pred_count[MANMADE] - gt_count[MANMADE]) == stolen


def test_class_that_never_occurs_is_nan_and_left_out_of_the_mean():
    gt = _make_street()
    pred = gt.clone()
    pred[120:124, 98:102, 1:5] = CAR  # predicted only: IoU 0, not NaN
    directions = torch.from_numpy(_subset_directions(step=4))
    counts = _rayiou_update(pred[None], gt[None], [ORIGIN], directions=directions)
    result = _rayiou_compute(*counts)
    per_class = result["per_class"]
    assert torch.all(per_class[:, CAR] == 0.0)
    never = [c for c in range(17) if c not in (ROAD, MANMADE, CAR)]
    assert torch.isnan(per_class[:, never]).all()
    expected = per_class[:, [ROAD, MANMADE, CAR]].mean(dim=1)
    torch.testing.assert_close(
        torch.stack([result["RayIoU@1"], result["RayIoU@2"], result["RayIoU@4"]]), expected
    )
    assert float(result["RayIoU"]) == pytest.approx(float(expected.mean()))
    # The paper's 15-class mean drops nothing here (road, manmade and car are all trained).
    restricted = _rayiou_compute(*counts, eval_classes=SELF_SUPERVISED_EVAL_IDS)
    assert float(restricted["RayIoU"]) == pytest.approx(float(result["RayIoU"]))


def test_random_scenes_with_several_origins_match_reference():
    gt = [_make_random_scene(1), _make_random_scene(2)]
    pred = [_perturb(gt[0], 10), _perturb(gt[1], 11)]
    origins = [
        torch.tensor([[0.98, 0.0, 1.84], [-9.5, 3.2, 1.9]], dtype=torch.float64),
        torch.tensor([[12.25, -4.75, 1.7]], dtype=torch.float32),
    ]
    directions = _subset_directions(step=37)
    counts, ref = _assert_counts_equal_reference(pred, gt, origins, directions)
    result = _rayiou_compute(*counts)
    ref_iou, ref_per_tau, ref_mean = ref_rayiou(*ref)
    np.testing.assert_allclose(result["per_class"].numpy(), ref_iou, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        [float(result[f"RayIoU@{t}"]) for t in (1, 2, 4)], ref_per_tau, rtol=0, atol=1e-12
    )
    assert float(result["RayIoU"]) == pytest.approx(ref_mean, abs=1e-12)
    assert 0.0 < ref_mean < 1.0


def test_float32_and_float64_origins_give_identical_results_equal_to_the_reference():
    gt = [_make_random_scene(7)]
    pred = [_perturb(gt[0], 8)]
    origins32 = torch.tensor(
        [[0.98, 0.0, 1.84], [-9.5, 3.2, 1.9], [12.3, -4.7, 1.7]], dtype=torch.float32
    )
    origins64 = origins32.double()  # the same values: only the dtype differs
    # All 14040 protocol rays: float32 arithmetic used to move some of them across voxel faces.
    by_dtype = [rayiou(torch.stack(pred), torch.stack(gt), [o]) for o in (origins32, origins64)]
    for key in ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "RayIoU_dynamic", "RayIoU_geo"):
        assert float(by_dtype[0][key]) == float(by_dtype[1][key]), key
    assert torch.equal(
        by_dtype[0]["per_class"].nan_to_num(-1), by_dtype[1]["per_class"].nan_to_num(-1)
    )
    assert 0.0 < float(by_dtype[0]["RayIoU"]) < 1.0
    directions = _subset_directions(step=29)
    counts32, ref = _assert_counts_equal_reference(pred, gt, [origins32], directions)
    counts64, _ = _assert_counts_equal_reference(pred, gt, [origins64], directions)
    for a, b in zip(counts32, counts64, strict=True):
        assert torch.equal(a, b)
    ref_iou, ref_per_tau, _ = ref_rayiou(*ref)
    result = _rayiou_compute(*counts32)
    np.testing.assert_array_equal(result["per_class"].numpy(), ref_iou)
    per_tau = [float(result[f"RayIoU@{t}"]) for t in (1, 2, 4)]
    np.testing.assert_allclose(per_tau, ref_per_tau, rtol=0, atol=1e-12)  # nanmean order


def test_merged_halves_equal_one_pass():
    gt = torch.stack([_make_random_scene(3), _make_random_scene(4)])
    pred = torch.stack([_perturb(gt[0], 5), _perturb(gt[1], 6)])
    origins = [ORIGIN, torch.tensor([[5.0, 5.0, 1.8], [-3.0, 0.5, 1.8]], dtype=torch.float64)]
    one_pass = RayIoU()
    one_pass.update(pred, gt, origins)
    first, second = RayIoU(), RayIoU()
    first.update(pred[:1], gt[:1], origins[:1])
    second.update(pred[1:], gt[1:], origins[1:])
    # What DDP's sum reduction does: add the states.
    for name in ("gt_count", "pred_count", "tp_count", "tp_occupied"):
        summed = getattr(first, name) + getattr(second, name)
        assert torch.equal(summed, getattr(one_pass, name))
        assert getattr(one_pass, name).dtype == torch.int64
    first.merge_state(second)
    merged, full = first.compute(), one_pass.compute()
    for key in ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "RayIoU_dynamic", "RayIoU_geo"):
        assert float(merged[key]) == float(full[key]) or (
            math.isnan(float(merged[key])) and math.isnan(float(full[key]))
        )
    torch.testing.assert_close(merged["per_class"], full["per_class"], equal_nan=True)
    # Counting is per ray over the whole set, not an average of per-sample scores.
    per_sample = [rayiou(pred[i : i + 1], gt[i : i + 1], origins[i : i + 1]) for i in range(2)]
    assert float(full["RayIoU"]) != pytest.approx(
        0.5 * sum(float(r["RayIoU"]) for r in per_sample), abs=1e-9
    )


@pytest.mark.usefixtures("hand_checks")
def test_bad_inputs_raise_clear_errors():
    gt = _make_street()[None]
    with pytest.raises(ValueError, match="pred: expected shape"):
        rayiou(gt[:, :100], gt, [ORIGIN])
    with pytest.raises(ValueError, match="integer tensor"):
        rayiou(gt.float(), gt, [ORIGIN])
    bad = gt.clone()
    bad[0, 0, 0, 0] = 255
    with pytest.raises(ValueError, match=r"gt: Occ3D ids must lie in 0..17"):
        rayiou(gt, bad, [ORIGIN])
    with pytest.raises(ValueError, match="one \\(k, 3\\) tensor per sample"):
        rayiou(gt, gt, [ORIGIN, ORIGIN])
    with pytest.raises(ValueError, match="eval_classes"):
        RayIoU(eval_classes=[17])
