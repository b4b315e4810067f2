"""``queryocc-bench data`` times the config's own training dataset, stage by stage, and leaves the
training code as it found it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from queryocc_pl.bench import data as bench
from queryocc_pl.cli.bench import main
from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache
from queryocc_pl.supervision import pseudo_points

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_demo_config_on_a_simtown_prints_the_json(
    simtown_root: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    originals = (
        pseudo_points.draw_frame_pixels,
        pseudo_points.lift_frame_pixels,
        PseudoLabelCache.open_depth,
    )
    argv = ["data", "--config", str(CONFIGS / "demo.yaml"), "--dataroot", str(simtown_root)]
    assert main([*argv, "--samples", "2"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["samples"] == 2
    assert result["queries"] == 20000  # configs/demo.yaml's supervision.n_queries
    assert (result["frames"], result["cameras"], result["threads"]) == (3, 6, 1)
    stages = result["stages_s"]
    # the pseudo-label source: the cache was opened, pixels drawn and lifted, queries made
    for name in ("pseudo_read", "draw", "images", "lift", "queries", "depth_targets"):
        assert stages[name] > 0.0, name
    assert "lidar_read" not in stages  # demo.yaml supervises with pseudo-labels only
    assert sum(stages.values()) <= 2.5 * result["s_per_sample"]  # medians of parts of it
    assert result["mb_read_per_sample"] > 0.1  # 3 frames x 6 cameras of cache + 6 JPEGs
    assert result["samples_per_s_per_core"] == pytest.approx(1.0 / result["s_per_sample"])
    # the timers are gone: training runs the plain functions again
    assert (
        pseudo_points.draw_frame_pixels,
        pseudo_points.lift_frame_pixels,
        PseudoLabelCache.open_depth,
    ) == originals


def test_data_block_moves_the_cache_with_the_dataroot(tmp_path: Path) -> None:
    data = bench.data_block(CONFIGS / "queryocc.yaml", str(tmp_path / "nusc"), "v1.0-mini")
    init = data["init_args"]
    assert init["dataroot"] == str(tmp_path / "nusc")
    assert init["pseudolabel_root"] == str(tmp_path / "nusc" / "pseudolabels")
    assert init["occ3d_root"] == str(tmp_path / "nusc" / "gts")
    assert init["version"] == "v1.0-mini"
    demo = bench.data_block(CONFIGS / "demo.yaml", None, None)
    assert demo["init_args"]["prepare_simtown"] is None  # a bench never generates a world


def test_bad_config_exits_2_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml: no such file" in capsys.readouterr().err
    no_data = tmp_path / "no-data.yaml"
    no_data.write_text("trainer: {}\n")
    assert main(["data", "--config", str(no_data)]) == 2
    assert "key 'data'" in capsys.readouterr().err
