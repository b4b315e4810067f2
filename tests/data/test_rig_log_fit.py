"""``queryocc-cli fit --config configs/rig.yaml`` through the console script on a tiny exported
rig log with distorted cameras: trains, validates on the val log (the lidar supervision's loss
and the depth figures along the lidar rays, ``val/depth_abs_rel`` being what the config's
checkpoint monitors), keeps the best checkpoint and exits 0."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from shipped_runs import CONFIGS, run_cli, tail

from simtown.config import SimConfig
from simtown.export_rig import export_rig

CONFIG = SimConfig(
    scenes=2, frames=3, seed=2, val_scenes=1, image_width=160, image_height=90,
    lidar_azimuth_steps=256,
)  # fmt: skip


@pytest.mark.slow
def test_fit_on_rig_logs_exits_0_with_validation(tmp_path: Path) -> None:
    root = export_rig(CONFIG, tmp_path / "simtown-rig", distorted=True)
    out = tmp_path / "out"
    result = run_cli(
        [
            "fit",
            "--config",
            str(CONFIGS / "rig.yaml"),
            f"--data.init_args.root={root}",
            "--data.init_args.supervision.n_queries=4096",
            "--data.init_args.supervision.points_per_frame=2000",
            "--trainer.max_steps=2",
            "--trainer.val_check_interval=2",
            "--trainer.limit_val_batches=2",
            "--trainer.accelerator=cpu",
            "--trainer.logger=lightning.pytorch.loggers.CSVLogger",
            f"--trainer.logger.init_args.save_dir={out}",
            f"--trainer.default_root_dir={out}",
            "--trainer.enable_progress_bar=false",
            "--trainer.enable_model_summary=false",
        ],
        timeout_s=420,
    )
    assert result.returncode == 0, tail(result)
    assert "Traceback" not in result.stderr
    (metrics,) = out.rglob("metrics.csv")
    rows = list(csv.DictReader(metrics.open()))
    validated = [r for r in rows if r.get("val/loss")]
    assert len(validated) == 1  # one validation, at step 2
    assert float(validated[0]["val/loss"]) > 0
    # the ground-truth-free depth figures the checkpoint monitors
    assert float(validated[0]["val/depth_abs_rel"]) > 0
    assert 0 <= float(validated[0]["val/depth_delta1"]) <= 1
    assert [p.name for p in out.rglob("best-*.ckpt")] == ["best-step=2.ckpt"]
