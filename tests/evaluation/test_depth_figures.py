"""StageEvaluator's ground-truth-free depth figures: logged at every validation, with or without
Occ3D labels, and the test report's ``depth`` entry (a test without labels writes the counts and
that entry)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from logging_module import LoggingModule
from ops_synthetic import _make_sample

from queryocc_pl.data import collate_samples
from queryocc_pl.evaluation.stage_evaluator import StageEvaluator
from queryocc_pl.metrics.depth_error import DEPTH_MAX_M, depth_error


def _make_depths(seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(pred, crossed, rays)`` of a batch of 2 samples x 16 rays (the last 3 padding)."""
    generator = torch.Generator().manual_seed(seed)
    rays = torch.zeros(2, 16, 8)
    rays[..., 7] = 1.0 + torch.rand(2, 16, generator=generator) * 40.0
    rays[:, 13:, 7] = 0.0
    crossed = torch.rand(2, 16, generator=generator) > 0.2
    pred = rays[..., 7] * (0.8 + 0.5 * torch.rand(2, 16, generator=generator))
    pred = torch.where(crossed, pred.clamp(min=0.1), DEPTH_MAX_M)
    return pred, crossed, rays


def test_a_validation_without_labels_logs_the_depth_figures(tmp_path: Path) -> None:
    evaluator = StageEvaluator("val", "self_supervised", occ_threshold=0.5)
    module = LoggingModule(tmp_path)
    batches = [_make_depths(0), _make_depths(1)]
    for pred, crossed, rays in batches:
        evaluator.update_depth(pred, crossed, rays)
    assert evaluator.end_epoch(module) is None  # no Occ3D labels: no report
    expected = depth_error(
        torch.cat([b[0] for b in batches]),
        torch.cat([b[2][..., 7] for b in batches]),
        torch.cat([b[1] for b in batches]),
    )
    for key in ("depth_abs_rel", "depth_delta1", "depth_no_crossing"):
        assert module.logged[f"val/{key}"] == pytest.approx(float(expected[key]), rel=1e-12)
    assert 0.0 < module.logged["val/depth_no_crossing"] < 1.0
    assert "val/mIoU" not in module.logged
    module.logged.clear()
    evaluator.end_epoch(module)  # reset: the next epoch without rays logs no figure
    assert not any(key.startswith("val/depth") for key in module.logged)


def test_a_test_without_labels_writes_the_counts_and_the_depth_entry(
    tmp_path: Path, capsys
) -> None:
    evaluator = StageEvaluator("test", "self_supervised", occ_threshold=0.5)
    module = LoggingModule(tmp_path)
    pred, crossed, rays = _make_depths(2)
    evaluator.update_depth(pred, crossed, rays)
    evaluator.end_epoch(module)
    written = json.loads((tmp_path / "test_metrics.json").read_text())
    assert written["num_samples"] == 0  # none scored against Occ3D labels
    assert "per_class" not in written
    entry = written["depth"]
    assert (entry["num_rays"], entry["num_samples"]) == (26, 2)
    assert entry["depth_abs_rel"] == pytest.approx(module.logged["test/depth_abs_rel"])
    assert (entry["step_m"], entry["max_depth_m"]) == (0.2, 80.0)
    printed = capsys.readouterr().out
    assert "depth along the input frames' sensor rays (26 rays of 2 samples" in printed
    assert "no test sample could be read" not in printed


def test_with_labels_the_report_holds_both(tmp_path: Path) -> None:
    evaluator = StageEvaluator("test", "self_supervised", occ_threshold=0.5)
    module = LoggingModule(tmp_path)
    batch = collate_samples([_make_sample(0)])
    gt = batch.occ3d_semantics
    evaluator.update_voxels((gt != 17).float(), gt.clone(), batch)
    pred, crossed, rays = _make_depths(3)
    evaluator.update_depth(pred, crossed, rays)
    report = evaluator.end_epoch(module)
    assert report is not None
    assert report["mIoU"] == pytest.approx(1.0)
    assert report["depth"]["depth_delta1"] == pytest.approx(module.logged["test/depth_delta1"])
    written = json.loads((tmp_path / "test_metrics.json").read_text())
    assert written["depth"] == report["depth"]
