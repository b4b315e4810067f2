"""``queryocc-eval`` scores the files it should: the prediction folder reconciled with its
``predict_report.json``, ambiguous inputs refused, and the report saying what was scored.

Each folder is written as ``queryocc-cli predict`` writes it (the real
:class:`~queryocc_pl.callbacks.OccupancyPredictionWriter`) or by hand (a submission made
elsewhere); the ground truth is the Occ3D sample's labels filed under several tokens, so a
prediction equal to them scores mIoU 1 and an all-free one lowers it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from nuscenes.nuscenes import NuScenes

from queryocc_pl.callbacks import OccupancyPredictionWriter
from queryocc_pl.classes import OCC3D_FREE_ID
from queryocc_pl.cli.evaluate import main
from queryocc_pl.cli.prediction_folder import EvaluationInputError
from queryocc_pl.cli.viz_inputs import index_gt_scenes
from queryocc_pl.evaluation.prediction import OccupancyPrediction

LABELS = Path(__file__).resolve().parents[1] / (
    "data/occ3d-sample/gts/scene-1077/29796060110c4163b07f06eff4af0753/labels.npz"
)
TOKENS = ("tok0", "tok1", "tok2", "tok3")


def _semantics() -> np.ndarray:
    with np.load(LABELS) as data:
        return data["semantics"]


def _make_gt_root(tmp_path: Path, tokens: tuple[str, ...] = TOKENS) -> Path:
    """``gts/scene-1077/<token>/labels.npz`` for every token (the same labels)."""
    root = tmp_path / "gts"
    for token in tokens:
        (root / "scene-1077" / token).mkdir(parents=True)
        shutil.copy(LABELS, root / "scene-1077" / token / "labels.npz")
    return root


def _predict_into(folder: Path, tokens: tuple[str, ...], free: bool = False) -> Path:
    """What one ``queryocc-cli predict`` run writes into ``folder``: ``<token>.npz`` (the ground
    truth, or all free with ``free``) and ``predict_report.json``, through the real writer."""
    trainer = pl.Trainer(
        accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False
    )
    module = pl.LightningModule()
    writer = OccupancyPredictionWriter(output_dir=str(folder))
    grid = np.full_like(_semantics(), OCC3D_FREE_ID) if free else _semantics()
    labels = torch.from_numpy(np.stack([grid] * len(tokens)))
    writer.on_predict_start(trainer, module)
    prediction = OccupancyPrediction(tokens=list(tokens), labels=labels)
    writer.write_on_batch_end(trainer, module, prediction, None, None, 0, 0)
    writer.on_predict_end(trainer, module)
    return folder


def _write_by_hand(folder: Path, tokens: tuple[str, ...]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for token in tokens:
        np.savez_compressed(folder / f"{token}.npz", pred=_semantics())
    return folder


def _eval(tmp_path: Path, pred_dir: Path, gt_root: Path, *extra: str) -> tuple[int, dict]:
    out = tmp_path / "metrics.json"
    out.unlink(missing_ok=True)
    argv = ["--pred-dir", str(pred_dir), "--gt-root", str(gt_root), "--out", str(out), *extra]
    rc = main(argv)
    return rc, (json.loads(out.read_text()) if out.exists() else {})


def _error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith("queryocc-eval: error: ")
    return line


def test_a_deleted_prediction_is_missing(tmp_path: Path, capsys) -> None:
    pred_dir = _predict_into(tmp_path / "pred", TOKENS)
    (pred_dir / "tok1.npz").unlink()
    rc, result = _eval(tmp_path, pred_dir, _make_gt_root(tmp_path))
    assert rc == 2  # before: the 3 others scored, exit 0
    assert not result
    line = _error_line(capsys)
    assert str(pred_dir / "predict_report.json") in line
    assert "1 listed sample(s) have no <sample_token>.npz (missing" in line
    assert "e.g. tok1" in line
    assert "--allow-report-mismatch" in line


def test_stale_files_of_an_earlier_run_are_extra(tmp_path: Path, capsys) -> None:
    pred_dir = _predict_into(tmp_path / "pred", TOKENS)
    _predict_into(pred_dir, TOKENS[:2])  # a second run of 2 samples into the same folder
    assert json.loads((pred_dir / "predict_report.json").read_text())["tokens"] == ["tok0", "tok1"]
    rc, _ = _eval(tmp_path, pred_dir, _make_gt_root(tmp_path))
    assert rc == 2  # before: all 4 files scored
    line = _error_line(capsys)
    assert "2 <sample_token>.npz file(s) are not listed (extra" in line
    assert "e.g. tok2, tok3" in line
    assert "predict into an empty folder" in line


def test_the_flag_scores_the_listed_files_and_records_the_mismatch(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    pred_dir = _predict_into(tmp_path / "pred", TOKENS, free=True)  # an earlier, poor run
    _predict_into(pred_dir, TOKENS[:3])
    (pred_dir / "tok2.npz").unlink()
    rc, result = _eval(tmp_path, pred_dir, _make_gt_root(tmp_path), "--allow-report-mismatch")
    assert rc == 0
    assert "does not match" in caplog.text
    assert "scoring the listed files that exist" in caplog.text
    assert result["num_samples"] == 2
    assert result["mIoU"] == 1.0  # the stale all-free tok3 is not scored
    source = result["source"]
    assert source["scored_tokens"] == ["tok0", "tok1"]
    assert source["reconciliation"] == {"missing": ["tok2"], "extra": ["tok3"]}
    assert source["predict_report"] == str(pred_dir / "predict_report.json")


def test_a_reconciled_folder_records_an_empty_mismatch(tmp_path: Path) -> None:
    pred_dir = _predict_into(tmp_path / "pred", TOKENS[:2])
    rc, result = _eval(tmp_path, pred_dir, _make_gt_root(tmp_path))
    assert rc == 0
    assert result["source"]["reconciliation"] == {"missing": [], "extra": []}
    assert result["source"]["scored_tokens"] == ["tok0", "tok1"]
    assert result["num_samples"] == 2


def test_a_report_without_tokens_cannot_reconcile_the_folder(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    pred_dir = _write_by_hand(tmp_path / "pred", TOKENS[:3])
    old = {"num_samples": 2, "bad_samples": 1, "bad_tokens": ["tokX"]}  # an older version's
    (pred_dir / "predict_report.json").write_text(json.dumps(old))
    rc, result = _eval(tmp_path, pred_dir, _make_gt_root(tmp_path))
    assert rc == 0
    assert "lists no tokens (written by an older version)" in caplog.text
    assert "scoring all 3 <sample_token>.npz file(s) found" in caplog.text
    assert result["bad_tokens"] == ["tokX"]
    assert result["source"]["reconciliation"] is None
    assert result["source"]["scored_tokens"] == ["tok0", "tok1", "tok2"]
    assert result["source"]["predict_report"] == str(pred_dir / "predict_report.json")


def test_without_a_report_every_file_is_scored_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    pred_dir = _write_by_hand(tmp_path / "pred", TOKENS[:2])
    rc, result = _eval(tmp_path, pred_dir, _make_gt_root(tmp_path))
    assert rc == 0
    assert f"no predict_report.json in {pred_dir}: scoring all 2" in caplog.text
    assert result["num_samples"] == 2
    assert result["source"]["predict_report"] is None
    assert result["source"]["reconciliation"] is None
    assert result["source"]["scored_tokens"] == ["tok0", "tok1"]


def test_a_token_under_two_scenes_names_both_ground_truths(tmp_path: Path, capsys) -> None:
    gt_root = _make_gt_root(tmp_path, ("tok0",))
    (gt_root / "scene-0001" / "tok0").mkdir(parents=True)
    np.savez_compressed(gt_root / "scene-0001" / "tok0" / "labels.npz", semantics=_semantics())
    pred_dir = _write_by_hand(tmp_path / "pred", ("tok0",))
    rc, _ = _eval(tmp_path, pred_dir, gt_root)
    assert rc == 2  # before: the later path won silently
    line = _error_line(capsys)
    assert "sample tok0 has two ground truths" in line
    assert str(gt_root / "scene-0001" / "tok0" / "labels.npz") in line
    assert str(gt_root / "scene-1077" / "tok0" / "labels.npz") in line
    # queryocc-viz reads the ground truth through the same index
    with pytest.raises(EvaluationInputError, match="sample tok0 has two ground truths"):
        index_gt_scenes(gt_root)


@pytest.mark.parametrize("second", ["tok0.npy", "tok0.npz.bak"])
def test_a_second_file_of_a_sample_is_refused(tmp_path: Path, second: str, capsys) -> None:
    pred_dir = _predict_into(tmp_path / "pred", ("tok0",))
    (pred_dir / second).write_bytes((pred_dir / "tok0.npz").read_bytes())
    rc, _ = _eval(tmp_path, pred_dir, _make_gt_root(tmp_path, ("tok0",)))
    assert rc == 2  # before: the .npz was scored, the other ignored without notice
    line = _error_line(capsys)
    assert f"{pred_dir / second}: a second file of sample tok0 beside tok0.npz" in line


def test_the_writers_pictures_are_not_second_files(tmp_path: Path) -> None:
    pred_dir = _predict_into(tmp_path / "pred", ("tok0",))
    for name in ("tok0_top.png", "tok0_cam.png"):
        (pred_dir / name).write_bytes(b"\x89PNG")
    rc, result = _eval(tmp_path, pred_dir, _make_gt_root(tmp_path, ("tok0",)))
    assert rc == 0
    assert result["source"]["scored_tokens"] == ["tok0"]


def test_prediction_keys_that_disagree_are_refused(tmp_path: Path, capsys) -> None:
    gt_root = _make_gt_root(tmp_path, ("tok0",))
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    semantics = _semantics()
    np.savez(pred_dir / "tok0.npz", pred=semantics, semantics=np.roll(semantics, 2, axis=0))
    rc, _ = _eval(tmp_path, pred_dir, gt_root)
    assert rc == 2  # before: 'pred' was scored, 'semantics' ignored
    line = _error_line(capsys)
    assert f"{pred_dir / 'tok0.npz'}: keys 'pred' and 'semantics' hold different" in line
    np.savez(pred_dir / "tok0.npz", pred=semantics, arr_0=semantics)  # the same twice: fine
    rc, result = _eval(tmp_path, pred_dir, gt_root)
    assert rc == 0
    assert result["mIoU"] == 1.0


def _lidarseg_argv(pred_dir: Path, dataroot: Path) -> list[str]:
    return [
        "lidarseg",
        f"--pred-dir={pred_dir}",
        f"--nuscenes-dataroot={dataroot}",
        "--nuscenes-version=v1.0-simtown",
    ]


def test_lidarseg_applies_the_same_reconciliation(
    simtown_root: Path, tmp_path: Path, capsys
) -> None:
    pred_dir = _predict_into(tmp_path / "pred", TOKENS[:2])
    _write_by_hand(pred_dir, ("stale",))
    assert main(_lidarseg_argv(pred_dir, simtown_root)) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("queryocc-eval lidarseg: error: ")
    assert "1 <sample_token>.npz file(s) are not listed (extra" in line
    assert "e.g. stale" in line


def test_lidarseg_ids_outside_the_trained_ones_are_refused(
    simtown_root: Path, tmp_path: Path, capsys
) -> None:
    nusc = NuScenes(version="v1.0-simtown", dataroot=str(simtown_root), verbose=False)
    sample = nusc.sample[0]
    sweep = simtown_root / nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["filename"]
    num_points = sweep.stat().st_size // 20  # 5 float32 per point
    ids = np.zeros(num_points, dtype=np.uint8)
    ids[::7] = 99  # before: counted as "no prediction" (only 255 means none), exit 0
    ids[1::7] = 255
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    path = pred_dir / f"{sample['token']}.npz"
    np.savez(path, lidarseg=ids, lidarseg_pseudo=np.full(num_points, 255, np.uint8))
    assert main(_lidarseg_argv(pred_dir, simtown_root)) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith(f"queryocc-eval lidarseg: error: {path}: key 'lidarseg' holds ")
    assert "value(s) in [99, 99], expected trained ids 0..14 or 255 (no prediction)" in line


# --- the same cases through the installed console script (exit status, stderr) ------------------
def _case_deleted(tmp_path: Path) -> tuple[Path, Path, tuple[str, ...]]:
    pred_dir = _predict_into(tmp_path / "pred", TOKENS)
    (pred_dir / "tok1.npz").unlink()
    return pred_dir, _make_gt_root(tmp_path), ("no <sample_token>.npz (missing", "e.g. tok1")


def _case_stale(tmp_path: Path) -> tuple[Path, Path, tuple[str, ...]]:
    pred_dir = _predict_into(tmp_path / "pred", TOKENS)
    _predict_into(pred_dir, TOKENS[:2])
    expected = (str(pred_dir / "predict_report.json"), "are not listed (extra", "e.g. tok2, tok3")
    return pred_dir, _make_gt_root(tmp_path), expected


def _case_two_ground_truths(tmp_path: Path) -> tuple[Path, Path, tuple[str, ...]]:
    gt_root = _make_gt_root(tmp_path, ("tok0",))
    (gt_root / "scene-0099" / "tok0").mkdir(parents=True)
    shutil.copy(LABELS, gt_root / "scene-0099" / "tok0" / "labels.npz")
    pred_dir = _write_by_hand(tmp_path / "pred", ("tok0",))
    return pred_dir, gt_root, ("sample tok0 has two ground truths", str(gt_root / "scene-0099"))


def _case_npy_beside_npz(tmp_path: Path) -> tuple[Path, Path, tuple[str, ...]]:
    pred_dir = _predict_into(tmp_path / "pred", ("tok0",))
    np.save(pred_dir / "tok0.npy", _semantics())
    expected = (f"{pred_dir / 'tok0.npy'}: a second file of sample tok0 beside tok0.npz",)
    return pred_dir, _make_gt_root(tmp_path, ("tok0",)), expected


def _case_keys_disagree(tmp_path: Path) -> tuple[Path, Path, tuple[str, ...]]:
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    semantics = _semantics()
    np.savez(pred_dir / "tok0.npz", pred=semantics, semantics=np.roll(semantics, 2, axis=0))
    expected = (f"{pred_dir / 'tok0.npz'}: keys 'pred' and 'semantics' hold different",)
    return pred_dir, _make_gt_root(tmp_path, ("tok0",)), expected


SCRIPT_CASES = {
    "deleted": _case_deleted,
    "stale": _case_stale,
    "two-ground-truths": _case_two_ground_truths,
    "npy-beside-npz": _case_npy_beside_npz,
    "keys-disagree": _case_keys_disagree,
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(SCRIPT_CASES))
def test_the_console_script_refuses_what_it_cannot_score(tmp_path: Path, case: str) -> None:
    from shipped_runs import assert_input_error, run_cli

    pred_dir, gt_root, expected = SCRIPT_CASES[case](tmp_path)
    out = tmp_path / "metrics.json"
    args = ["--pred-dir", str(pred_dir), "--gt-root", str(gt_root), "--out", str(out)]
    result = run_cli(args, script="queryocc-eval", timeout_s=120)
    assert_input_error(result, "queryocc-eval", *expected)
    assert not out.exists()


@pytest.mark.slow
def test_the_lidarseg_console_script_refuses_untrained_ids(
    simtown_root: Path, tmp_path: Path
) -> None:
    from shipped_runs import assert_input_error, run_cli

    nusc = NuScenes(version="v1.0-simtown", dataroot=str(simtown_root), verbose=False)
    sample = nusc.sample[0]
    sweep = simtown_root / nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["filename"]
    ids = np.zeros(sweep.stat().st_size // 20, dtype=np.uint8)
    ids[::7] = 99
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    path = pred_dir / f"{sample['token']}.npz"
    np.savez(path, lidarseg=ids, lidarseg_pseudo=np.full(ids.shape, 255, np.uint8))
    result = run_cli(_lidarseg_argv(pred_dir, simtown_root), script="queryocc-eval", timeout_s=120)
    assert_input_error(
        result, "queryocc-eval lidarseg", f"{path}: key 'lidarseg' holds ", "value(s) in [99, 99]"
    )
