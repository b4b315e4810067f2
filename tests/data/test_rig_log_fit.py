"""``queryocc-cli fit --config configs/rig.yaml`` through the console script on a tiny exported
rig log with distorted cameras: trains, validates on the val log (the lidar supervision's loss
and the depth figures along the lidar rays, ``val/depth_abs_rel`` being what the config's
checkpoint monitors), keeps the best checkpoint and exits 0; ``queryocc-viz`` then draws the val
log's prediction from that checkpoint (a rig log has no Occ3D ground truth: the page shows the
prediction alone)."""

from __future__ import annotations

from pathlib import Path

import pytest
from rig_log_compare import FIT_CONFIG, assert_validated_once, fit_arguments
from shipped_runs import CONFIGS, run_cli, tail

from simtown.export_rig import export_rig


@pytest.mark.slow
def test_fit_on_rig_logs_exits_0_with_validation(tmp_path: Path) -> None:
    root = export_rig(FIT_CONFIG, tmp_path / "simtown-rig", distorted=True)
    out = tmp_path / "out"
    result = run_cli(fit_arguments(CONFIGS / "rig.yaml", root, out), timeout_s=420)
    assert result.returncode == 0, tail(result)
    assert "Traceback" not in result.stderr
    assert_validated_once(out)
    (best,) = out.rglob("best-*.ckpt")
    page = tmp_path / "scene.html"
    viz = [
        "--config",
        str(CONFIGS / "rig.yaml"),
        "--set",
        f"data.init_args.root={root}",
        "--ckpt",
        str(best),
        "--keyframes",
        "0:2",
        "--out",
        str(page),
    ]
    result = run_cli(viz, script="queryocc-viz", timeout_s=420)
    assert result.returncode == 0, tail(result)
    assert page.stat().st_size > 100_000  # the page with plotly.js inlined
    assert "scene-0001" in result.stdout + result.stderr + page.read_text()[:200_000]
