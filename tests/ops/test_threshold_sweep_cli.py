"""``--model.init_args.threshold_sweep`` through ``queryocc-cli`` (its ``cli_main``, in-process)
with the shipped demo config: test writes the sweep into ``test_metrics.json`` (the row at ``occ_threshold``
equal to the main metrics) and logs the best threshold; validate prints the table."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from shipped_runs import cli_in_process, demo_csv_args

_args = demo_csv_args


def test_threshold_sweep_in_test_and_validate(
    simtown_root: Path, demo_checkpoint: Path, tmp_path: Path
) -> None:
    checkpoint = demo_checkpoint
    # after one step nearly everything is free at 0.5: low thresholds give non-trivial numbers
    sweep = [
        "--model.init_args.occ_threshold=0.02",
        "--model.init_args.threshold_sweep=[0.5,0.02,0.01]",
        # two of the four val keyframes: what is compared is one pass against itself
        "--trainer.limit_test_batches=2",
        "--trainer.limit_val_batches=2",
    ]
    _, test_stdout = cli_in_process(
        ["test", *_args(simtown_root, tmp_path / "test"), f"--ckpt_path={checkpoint}", *sweep]
    )
    assert "test: occupancy threshold sweep (percent)" in test_stdout
    (report_path,) = (tmp_path / "test").rglob("test_metrics.json")
    report = json.loads(report_path.read_text())
    entry = report["threshold_sweep"]
    assert entry["by"] == "RayIoU"
    rows = {row["threshold"]: row for row in entry["rows"]}
    assert sorted(rows) == [0.01, 0.02, 0.5]
    for key in ("RayIoU", "mIoU", "IoU_geo", "RayIoU_geo"):
        assert rows[0.02][key] == report[key], key  # the same pass, the same threshold
    best = max(rows.values(), key=lambda r: (r["RayIoU"] or -1.0, -r["threshold"]))
    assert entry["best_threshold"] == best["threshold"]
    (metrics_csv,) = (tmp_path / "test").rglob("metrics.csv")
    with metrics_csv.open() as f:
        logged = {k: v for row in csv.DictReader(f) for k, v in row.items() if v}
    assert float(logged["test/best_threshold"]) == entry["best_threshold"]
    assert float(logged["test/threshold_0.01/RayIoU"]) == pytest.approx(
        rows[0.01]["RayIoU"], rel=1e-6
    )

    _, validate_stdout = cli_in_process(
        ["validate", *_args(simtown_root, tmp_path / "val"), f"--ckpt_path={checkpoint}", *sweep]
    )
    assert "val: occupancy threshold sweep (percent)" in validate_stdout
    assert "<- best RayIoU" in validate_stdout
