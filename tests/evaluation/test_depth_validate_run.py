"""``queryocc-cli validate`` of the demo config (in-process) logs the ground-truth-free depth
figures beside the Occ3D metrics."""

from __future__ import annotations

import csv
import math
from pathlib import Path

from shipped_runs import cli_in_process, demo_csv_args


def test_a_demo_validate_logs_the_depth_figures(
    simtown_root: Path, demo_checkpoint: Path, tmp_path: Path
) -> None:
    cli_in_process(
        [
            "validate",
            *demo_csv_args(simtown_root, tmp_path),
            f"--ckpt_path={demo_checkpoint}",
            "--trainer.limit_val_batches=2",
        ]
    )
    (metrics_csv,) = tmp_path.rglob("metrics.csv")
    with metrics_csv.open() as f:
        (row,) = [r for r in csv.DictReader(f) if r.get("val/depth_abs_rel")]
    abs_rel, delta1 = float(row["val/depth_abs_rel"]), float(row["val/depth_delta1"])
    no_crossing = float(row["val/depth_no_crossing"])
    assert math.isfinite(abs_rel)
    assert abs_rel >= 0.0
    assert 0.0 <= delta1 <= 1.0
    assert 0.0 <= no_crossing <= 1.0
    assert row["val/RayIoU"] != ""  # the Occ3D metrics of the same epoch are still there
