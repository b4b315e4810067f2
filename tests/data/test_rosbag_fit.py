"""``queryocc-cli fit --config configs/rig.yaml`` through the console script on rig logs that
``queryocc-import rosbag`` (the console script) made from ROS 2 bags of a tiny distorted simtown:
trains, validates on the val log (``val/depth_abs_rel``) and exits 0."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rig_log_compare import (
    FIT_CONFIG,
    assert_validated_once,
    fit_arguments,
    rosbag_import_arguments,
)
from shipped_runs import CONFIGS, run_cli, tail

from simtown.export_rosbag import export_rosbag


@pytest.mark.slow
def test_fit_on_imported_bags_exits_0_with_validation(tmp_path: Path) -> None:
    bags = export_rosbag(FIT_CONFIG, tmp_path / "bags", "rosbag2", distorted=True)
    splits = json.loads((bags / "splits.json").read_text())
    root = tmp_path / "imported"
    for split, scenes in splits.items():
        for scene in scenes:
            result = run_cli(
                rosbag_import_arguments(bags / scene, root, "--split", split),
                timeout_s=120,
                script="queryocc-import",
            )
            assert result.returncode == 0, tail(result)
    assert json.loads((root / "splits.json").read_text()) == splits
    out = tmp_path / "out"
    result = run_cli(fit_arguments(CONFIGS / "rig.yaml", root, out), timeout_s=420)
    assert result.returncode == 0, tail(result)
    assert "Traceback" not in result.stderr
    assert_validated_once(out)
