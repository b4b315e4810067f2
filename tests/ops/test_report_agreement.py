"""One checkpoint scored two ways through the console scripts' entry functions (in-process):
``queryocc-cli test`` (``test_metrics.json``) and ``queryocc-cli predict`` (the config's
prediction writer, no extra flag) followed by ``queryocc-eval --out`` give the same report keys
and the same numbers, with the one NaN policy: an undefined value is null in both files and not
logged."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from shipped_runs import cli_in_process, demo_csv_args

from queryocc_pl.cli.evaluate import main as eval_main
from queryocc_pl.metrics.report import SCALAR_KEYS

_csv_overrides = demo_csv_args


#: After one step nearly every voxel is free at 0.5; a low threshold gives non-trivial numbers.
SCORING = ["--model.init_args.occ_threshold=0.02"]


def _logged(metrics_csv: Path) -> dict[str, str]:
    """Column -> the last non-empty value of a CSVLogger ``metrics.csv``."""
    values: dict[str, str] = {}
    with metrics_csv.open() as f:
        for row in csv.DictReader(f):
            values.update({k: v for k, v in row.items() if v not in ("", None)})
    return values


def test_test_and_predict_then_eval_report_the_same_metrics(
    simtown_root: Path, demo_checkpoint: Path, tmp_path: Path
) -> None:
    checkpoint = demo_checkpoint
    cli_in_process(
        [
            "test",
            *_csv_overrides(simtown_root, tmp_path / "test"),
            f"--ckpt_path={checkpoint}",
            *SCORING,
        ]
    )
    (test_json,) = (tmp_path / "test").rglob("test_metrics.json")
    from_test = json.loads(test_json.read_text())

    cli_in_process(
        [
            "predict",
            *_csv_overrides(simtown_root, tmp_path / "pred"),
            f"--ckpt_path={checkpoint}",
            *SCORING,
        ]
    )
    (predict_report,) = (tmp_path / "pred").rglob("predict_report.json")
    pred_dir = predict_report.parent
    assert pred_dir.name == "predictions"  # <log dir>/predictions: the writer's default
    counts = json.loads(predict_report.read_text())
    assert counts == {"num_samples": from_test["num_samples"], "bad_samples": 0, "bad_tokens": []}
    assert len(list(pred_dir.glob("*.npz"))) == from_test["num_samples"] == 4

    eval_json = tmp_path / "eval.json"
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

    # the same schema ...
    assert list(from_eval) == list(from_test)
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
    (metrics_csv,) = (tmp_path / "test").rglob("metrics.csv")
    logged = _logged(metrics_csv)
    for key in SCALAR_KEYS:
        if from_test[key] is None:
            assert f"test/{key}" not in logged, key
        else:
            # logged as float32 tensors by Lightning
            assert float(logged[f"test/{key}"]) == pytest.approx(from_test[key], rel=1e-6), key
