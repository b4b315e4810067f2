"""OccupancyIoU against an independent NumPy confusion-matrix reference, both protocols."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from queryocc_pl.metrics.occupancy_iou import OccupancyIoU, occupancy_iou

FREE = 17
DYNAMIC = (2, 3, 4, 5, 6, 7, 9, 10)
SELF_SUPERVISED = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 14, 15, 16)


def _make_batch(seed: int, batch: int = 2):
    rng = np.random.default_rng(seed)
    gt = rng.choice(18, size=(batch, 200, 200, 16), p=[0.02] * 17 + [0.66]).astype(np.uint8)
    pred = gt.copy()
    noise = rng.random(gt.shape) < 0.3
    pred[noise] = rng.integers(0, 18, size=int(noise.sum()))
    mask = rng.random(gt.shape) < 0.7
    return pred, gt, mask


def _ref_scores(pred, gt, mask, protocol):
    """Plain NumPy: one confusion matrix over all voxels, then IoU per class."""
    valid = mask.copy()
    if protocol == "self_supervised":
        valid &= (gt != 0) & (gt != 12)
    confusion = np.zeros((18, 18), dtype=np.int64)
    np.add.at(confusion, (gt[valid].astype(int), pred[valid].astype(int)), 1)
    iou = np.full(18, np.nan)
    for c in range(18):
        tp = confusion[c, c]
        union = confusion[c, :].sum() + confusion[:, c].sum() - tp
        if union > 0:
            iou[c] = tp / union
    ids = SELF_SUPERVISED if protocol == "self_supervised" else tuple(range(17))
    g_occ, p_occ = gt[valid] != FREE, pred[valid] != FREE
    geo = (g_occ & p_occ).sum() / (g_occ | p_occ).sum()
    return confusion, iou, np.nanmean(iou[list(ids)]), np.nanmean(iou[list(DYNAMIC)]), geo


@pytest.mark.parametrize("protocol", ["occ3d", "self_supervised"])
def test_matches_numpy_confusion_reference(protocol):
    pred, gt, mask = _make_batch(0)
    metric = OccupancyIoU(protocol=protocol)
    metric.update(torch.from_numpy(pred), torch.from_numpy(gt), torch.from_numpy(mask))
    result = metric.compute()
    confusion, iou, miou, dynamic, geo = _ref_scores(pred, gt, mask, protocol)
    np.testing.assert_array_equal(metric.confusion.numpy(), confusion)
    assert float(result["mIoU"]) == pytest.approx(miou, abs=1e-12)
    assert float(result["mIoU_dynamic"]) == pytest.approx(dynamic, abs=1e-12)
    assert float(result["IoU_geo"]) == pytest.approx(geo, abs=1e-12)
    evaluated = [*list(SELF_SUPERVISED if protocol == "self_supervised" else range(17)), FREE]
    np.testing.assert_allclose(result["per_class"].numpy()[evaluated], iou[evaluated], atol=1e-12)
    if protocol == "self_supervised":
        assert torch.isnan(result["per_class"][[0, 12]]).all()
        assert int(metric.confusion[[0, 12]].sum()) == 0  # removed from the mask


def test_hand_made_numbers():
    gt = torch.full((1, 200, 200, 16), FREE, dtype=torch.uint8)
    pred = gt.clone()
    gt[0, :2, 0, 0] = 4  # two car voxels
    pred[0, 0, 0, 0] = 4  # one found
    pred[0, 5, 5, 5] = 4  # one false positive
    gt[0, 9, 9, 9] = 0  # "others", only dropped by the self-supervised protocol
    mask = torch.ones_like(gt, dtype=torch.bool)
    occ3d = occupancy_iou(pred, gt, mask, "occ3d")
    assert float(occ3d["per_class"][4]) == pytest.approx(1 / 3)  # TP 1, FP 1, FN 1
    assert float(occ3d["per_class"][0]) == 0.0
    assert float(occ3d["mIoU"]) == pytest.approx((1 / 3 + 0.0) / 2)
    assert float(occ3d["mIoU_dynamic"]) == pytest.approx(1 / 3)
    assert float(occ3d["IoU_geo"]) == pytest.approx(1 / 4)  # 1 of 4 occupied-in-either voxels
    ssl = occupancy_iou(pred, gt, mask, "self_supervised")
    assert float(ssl["mIoU"]) == pytest.approx(1 / 3)
    assert float(ssl["IoU_geo"]) == pytest.approx(1 / 3)
    # Outside the camera mask nothing counts.
    hidden = mask.clone()
    hidden[0, 5, 5, 5] = False
    assert float(occupancy_iou(pred, gt, hidden)["per_class"][4]) == pytest.approx(1 / 2)


def test_merged_halves_equal_one_pass():
    pred, gt, mask = (torch.from_numpy(a) for a in _make_batch(1, batch=2))
    one_pass = OccupancyIoU()
    one_pass.update(pred, gt, mask)
    first, second = OccupancyIoU(), OccupancyIoU()
    first.update(pred[:1], gt[:1], mask[:1])
    second.update(pred[1:], gt[1:], mask[1:])
    assert torch.equal(first.confusion + second.confusion, one_pass.confusion)
    assert one_pass.confusion.dtype == torch.int64
    first.merge_state(second)
    merged, full = first.compute(), one_pass.compute()
    torch.testing.assert_close(merged["per_class"], full["per_class"], equal_nan=True)
    assert float(merged["mIoU"]) == float(full["mIoU"])


@pytest.mark.usefixtures("hand_checks")
def test_bad_inputs_raise_clear_errors():
    pred, gt, mask = (torch.from_numpy(a) for a in _make_batch(2, batch=1))
    with pytest.raises(ValueError, match="protocol"):
        OccupancyIoU(protocol="sparse")
    with pytest.raises(ValueError, match="mask_camera: expected equal shapes"):
        occupancy_iou(pred, gt, mask[:, :100])
    with pytest.raises(ValueError, match=r"pred: Occ3D ids must lie in 0\.\.17"):
        occupancy_iou(torch.full_like(pred, 255), gt, mask)
