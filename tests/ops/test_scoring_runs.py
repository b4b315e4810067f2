"""The suite's demo checkpoint scored every way a user scores a run, through the console
scripts' entry functions (in-process): ``queryocc-cli test`` (``test_metrics.json``, with the
lidar-segmentation keys and a threshold sweep), ``queryocc-cli predict`` (the config's prediction
writer) followed by ``queryocc-eval`` and ``queryocc-eval lidarseg``, and ``queryocc-cli
validate`` with the sweep. One test run and one predict run serve every test of this file.

* The test report and an evaluation of the predicted files agree: the same report keys and the
  same numbers, with the one NaN policy (an undefined value is null in both files, not logged).
* Lidar segmentation (simtown writes nuScenes-lidarseg): the test run scores the model and the
  pseudo-labels at the keyframes' lidar points; predict writes per-point ids; ``queryocc-eval
  lidarseg`` scores them against the devkit's labels and agrees with the test run; a dataroot
  without lidarseg is a one-line error (exit 2).
* ``--model.init_args.threshold_sweep``: test writes the sweep into ``test_metrics.json`` (the row
  at ``occ_threshold`` equal to the main metrics) and logs the best threshold; validate prints the
  table.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from shipped_runs import cli_in_process, demo_csv_args

from queryocc_pl.cli.evaluate import main as eval_main
from queryocc_pl.formats.lidarseg_labels import lidarseg_train_table, read_lidarseg_bin
from queryocc_pl.metrics.report import SCALAR_KEYS

#: After one step nearly every voxel is free at 0.5; a low threshold gives non-trivial numbers.
THRESHOLD = 0.02
SCORING = [f"--model.init_args.occ_threshold={THRESHOLD}", "--data.init_args.lidarseg=true"]
SWEEP = [f"--model.init_args.threshold_sweep=[0.5,{THRESHOLD},0.01]"]
#: the test report's sections that an evaluation of Occ3D files has no inputs for (``depth``:
#: the model marched along the input frames' sensor rays)
TEST_ONLY_SECTIONS = {"lidarseg", "threshold_sweep", "depth"}


def _logged(metrics_csv: Path) -> dict[str, str]:
    """Column -> the last non-empty value of a CSVLogger ``metrics.csv``."""
    values: dict[str, str] = {}
    with metrics_csv.open() as f:
        for row in csv.DictReader(f):
            values.update({k: v for k, v in row.items() if v not in ("", None)})
    return values


@pytest.fixture(scope="module")
def runs(
    simtown_root: Path, demo_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("scoring")
    checkpoint = f"--ckpt_path={demo_checkpoint}"
    _, test_stdout = cli_in_process(
        ["test", *demo_csv_args(simtown_root, out / "test"), checkpoint, *SCORING, *SWEEP]
    )
    cli_in_process(["predict", *demo_csv_args(simtown_root, out / "pred"), checkpoint, *SCORING])
    (report,) = (out / "test").rglob("test_metrics.json")
    (metrics_csv,) = (out / "test").rglob("metrics.csv")
    (predict_report,) = (out / "pred").rglob("predict_report.json")
    return {
        "out": out,
        "report": json.loads(report.read_text()),
        "metrics_csv": metrics_csv,
        "test_stdout": test_stdout,
        "predict_report": predict_report,
        "pred_dir": predict_report.parent,
    }


# ------------------------------------------------------------------ test vs predict + eval
def test_test_and_predict_then_eval_report_the_same_metrics(
    runs: dict[str, Any], simtown_root: Path
) -> None:
    from_test = runs["report"]
    pred_dir = runs["pred_dir"]
    assert pred_dir.name == "predictions"  # <log dir>/predictions: the writer's default
    counts = json.loads(runs["predict_report"].read_text())
    assert counts["num_samples"] == from_test["num_samples"]
    assert (counts["bad_samples"], counts["bad_tokens"]) == (0, [])
    assert len(list(pred_dir.glob("*.npz"))) == from_test["num_samples"] == 4

    eval_json = runs["out"] / "eval.json"
    code = eval_main(
        [
            "--pred-dir",
            str(pred_dir),
            "--gt-root",
            str(simtown_root / "gts"),
            "--nuscenes-dataroot",
            str(simtown_root),
            "--nuscenes-version",
            "v1.0-simtown",
            "--protocol",
            from_test["protocol"],
            "--out",
            str(eval_json),
        ]
    )
    assert code == 0
    from_eval = json.loads(eval_json.read_text())

    # the same schema (the test run's lidarseg and sweep sections aside) ...
    assert set(from_test) - set(from_eval) == TEST_ONLY_SECTIONS
    assert list(from_eval) == [key for key in from_test if key not in TEST_ONLY_SECTIONS]
    assert set(SCALAR_KEYS) <= set(from_test)
    assert from_test["source"]["command"] == "test"
    assert from_eval["source"]["command"] == "eval"
    assert from_eval["source"]["num_ground_truth"] == 8  # both scenes' keyframes; 4 scored
    # ... and the same numbers, exactly (integer counts, the same float64 divisions)
    for key in ("protocol", "num_samples", "bad_samples", "bad_tokens", *SCALAR_KEYS):
        assert from_eval[key] == from_test[key], key
    assert from_eval["per_class"] == from_test["per_class"]
    assert 0.0 < from_test["mIoU"] < 1.0
    assert 0.0 < from_test["RayIoU"] < 1.0

    # the NaN policy: null in both files (compared above), and logged only where defined
    nulls = [name for name, row in from_test["per_class"].items() if None in row.values()]
    assert "others" in nulls  # the self-supervised protocol does not score it
    logged = _logged(runs["metrics_csv"])
    for key in SCALAR_KEYS:
        if from_test[key] is None:
            assert f"test/{key}" not in logged, key
        else:
            # logged as float32 tensors by Lightning
            assert float(logged[f"test/{key}"]) == pytest.approx(from_test[key], rel=1e-6), key


# ------------------------------------------------------------------ lidar segmentation
def test_test_run_reports_model_and_pseudo_label_scores(runs: dict[str, Any]) -> None:
    lidarseg = runs["report"]["lidarseg"]
    model, pseudo = lidarseg["model"], lidarseg["pseudo_labels"]
    assert model["num_points"] == pseudo["num_points"] > 10_000
    assert model["coverage"] == 1.0  # the model answers at every point
    # simtown's pseudo-labels are the renderer's classes: right wherever a camera sees the point
    assert 0.3 < pseudo["coverage"] < 1.0
    assert pseudo["accuracy"] / pseudo["coverage"] > 0.9
    for scores in (model, pseudo):
        assert np.asarray(scores["confusion"]).sum() == scores["num_points"]
        assert scores["recall"] == pytest.approx(scores["accuracy"])
    assert "lidar segmentation" in runs["test_stdout"]


def test_predict_writes_per_point_ids_aligned_with_the_sweep(
    runs: dict[str, Any], simtown_root: Path
) -> None:
    nusc = NuScenes(version="v1.0-simtown", dataroot=str(simtown_root), verbose=False)
    table = lidarseg_train_table(nusc.lidarseg_idx2name_mapping)
    files = {r["sample_data_token"]: r["filename"] for r in nusc.lidarseg}
    paths = sorted(runs["pred_dir"].glob("*.npz"))
    assert paths
    for path in paths:
        sd_token = nusc.get("sample", path.stem)["data"]["LIDAR_TOP"]
        with np.load(path) as data:
            assert data["pred"].shape == (200, 200, 16)
            model, pseudo = data["lidarseg"], data["lidarseg_pseudo"]
        labels = table[read_lidarseg_bin(simtown_root / files[sd_token], len(model))]
        assert model.dtype == pseudo.dtype == np.uint8
        assert model.max() < 15  # always a class
        seen = pseudo != 255
        assert (pseudo[seen & (labels >= 0)] == labels[seen & (labels >= 0)]).mean() > 0.9


def test_eval_lidarseg_agrees_with_the_test_run(
    runs: dict[str, Any], simtown_root: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = runs["out"] / "eval-lidarseg.json"
    code = eval_main(
        [
            "lidarseg",
            f"--pred-dir={runs['pred_dir']}",
            f"--nuscenes-dataroot={simtown_root}",
            "--nuscenes-version=v1.0-simtown",
            f"--out={out}",
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert "per-class IoU" in capsys.readouterr().out
    evaluated = json.loads(out.read_text())["lidarseg"]
    tested = runs["report"]["lidarseg"]
    for source in ("model", "pseudo_labels"):
        assert evaluated[source]["confusion"] == tested[source]["confusion"], source
        assert evaluated[source]["IoU"] == pytest.approx(tested[source]["IoU"])


def test_eval_lidarseg_errors_name_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as help_exit:
        eval_main(["lidarseg", "--help"])
    assert help_exit.value.code == 0
    assert "--nuscenes-dataroot" in capsys.readouterr().out
    bad = tmp_path / "pred"
    bad.mkdir()
    np.savez(bad / "sometoken.npz", pred=np.zeros((200, 200, 16), np.uint8))
    code = eval_main(["lidarseg", f"--pred-dir={bad}", f"--nuscenes-dataroot={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 2
    assert "Traceback" not in err
    (line,) = [line for line in err.splitlines() if "error:" in line]
    assert line.startswith("queryocc-eval lidarseg: error:")
    assert "lidarseg.json" in line


# ------------------------------------------------------------------ the threshold sweep
def test_threshold_sweep_in_the_test_report_and_log(runs: dict[str, Any]) -> None:
    assert "test: occupancy threshold sweep (percent)" in runs["test_stdout"]
    report = runs["report"]
    entry = report["threshold_sweep"]
    assert entry["by"] == "RayIoU"
    rows = {row["threshold"]: row for row in entry["rows"]}
    assert sorted(rows) == [0.01, THRESHOLD, 0.5]
    for key in ("RayIoU", "mIoU", "IoU_geo", "RayIoU_geo"):
        assert rows[THRESHOLD][key] == report[key], key  # the same pass, the same threshold
    best = max(rows.values(), key=lambda r: (r["RayIoU"] or -1.0, -r["threshold"]))
    assert entry["best_threshold"] == best["threshold"]
    logged = _logged(runs["metrics_csv"])
    assert float(logged["test/best_threshold"]) == entry["best_threshold"]
    assert float(logged["test/threshold_0.01/RayIoU"]) == pytest.approx(
        rows[0.01]["RayIoU"], rel=1e-6
    )


@pytest.mark.slow  # the same sweep as the test run above, in the validate stage
def test_threshold_sweep_in_validate(
    simtown_root: Path, demo_checkpoint: Path, tmp_path: Path
) -> None:
    _, validate_stdout = cli_in_process(
        [
            "validate",
            *demo_csv_args(simtown_root, tmp_path),
            f"--ckpt_path={demo_checkpoint}",
            f"--model.init_args.occ_threshold={THRESHOLD}",
            *SWEEP,
            "--trainer.limit_val_batches=1",
        ]
    )
    assert "val: occupancy threshold sweep (percent)" in validate_stdout
    assert "<- best RayIoU" in validate_stdout
