"""StageEvaluator: one stage's metrics, tally and report, fed without a network."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from logging_module import LoggingModule
from ops_synthetic import _make_sample

from queryocc_pl.data import collate_samples
from queryocc_pl.evaluation.stage_evaluator import StageEvaluator
from queryocc_pl.evaluation.tally import EvalTally
from queryocc_pl.supervision.losses import LossOutput


def _make_loss(total: float, finite: bool = True) -> LossOutput:
    return LossOutput(
        total=torch.tensor(total), terms={}, present={}, per_sample=torch.zeros(1), finite=finite
    )


def _feed_perfect(evaluator: StageEvaluator) -> None:
    """One batch of sample 0 predicted exactly: occupied where its ground truth is not free."""
    batch = collate_samples([_make_sample(0)])
    gt = batch.occ3d_semantics
    prob = (gt != 17).float()
    evaluator.update_voxels(prob, gt.clone(), batch)


def test_a_test_epoch_logs_prints_and_writes_its_report(tmp_path: Path, capsys) -> None:
    evaluator = StageEvaluator("test", "self_supervised", occ_threshold=0.5, thresholds=[0.5])
    module = LoggingModule(tmp_path)
    evaluator.start_epoch()
    evaluator.add_bad_tokens(["broken"])
    evaluator.update_loss(_make_loss(2.0), batch_size=1)
    evaluator.update_loss(_make_loss(float("nan"), finite=False), batch_size=1)  # left out
    _feed_perfect(evaluator)
    report = evaluator.end_epoch(module)

    assert report is not None
    assert (report["num_samples"], report["bad_samples"], report["bad_tokens"]) == (
        1,
        1,
        ["broken"],
    )
    assert report["source"] == {"command": "test", "occ_threshold": 0.5}
    assert report["mIoU"] == pytest.approx(1.0)
    assert report["IoU_geo"] == pytest.approx(1.0)
    assert report["threshold_sweep"]["best_threshold"] == 0.5
    assert module.logged["test/loss"] == pytest.approx(2.0)
    assert module.logged["test/bad_samples"] == 1.0
    assert module.logged["test/mIoU"] == pytest.approx(1.0)
    assert module.logged["test/best_threshold"] == 0.5
    assert module.logged["test/mIoU_dynamic"] == pytest.approx(1.0)  # the car column
    written = json.loads((tmp_path / "test_metrics.json").read_text())
    assert written["num_samples"] == 1
    assert written["bad_tokens"] == ["broken"]
    printed = capsys.readouterr().out
    assert "test: occupancy threshold sweep (percent)" in printed
    assert "1 unreadable test sample(s) left out: ['broken']" in printed
    assert f"test metrics written to {tmp_path / 'test_metrics.json'}" in printed
    # the next epoch starts from nothing
    assert evaluator.tally == EvalTally()


def test_a_validation_epoch_writes_nothing_and_an_empty_one_logs_nothing(tmp_path: Path) -> None:
    evaluator = StageEvaluator("val", "occ3d", occ_threshold=0.5)
    module = LoggingModule(tmp_path)
    _feed_perfect(evaluator)
    report = evaluator.end_epoch(module)
    assert report is not None
    assert report["num_samples"] == 1
    assert module.logged["val/bad_samples"] == 0.0
    assert "val/mIoU" in module.logged
    assert not (tmp_path / "test_metrics.json").exists()
    module.logged.clear()
    assert evaluator.end_epoch(module) is None  # nothing fed: no report, no scalar
    assert module.logged == {}


def test_an_all_unreadable_test_writes_the_counts_only(tmp_path: Path, capsys) -> None:
    evaluator = StageEvaluator("test", "self_supervised", occ_threshold=0.5)
    module = LoggingModule(tmp_path)
    evaluator.add_bad_tokens(["a", "b"])
    assert evaluator.end_epoch(module) is None
    written = json.loads((tmp_path / "test_metrics.json").read_text())
    assert (written["num_samples"], written["bad_tokens"]) == (0, ["a", "b"])
    assert "per_class" not in written
    assert "no test sample could be read: no metrics" in capsys.readouterr().out


def test_the_evaluator_adds_nothing_to_a_checkpoint() -> None:
    evaluator = StageEvaluator("val", "self_supervised", occ_threshold=0.5, thresholds=[0.3])
    _feed_perfect(evaluator)
    assert evaluator.state_dict() == {}
