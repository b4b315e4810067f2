import argparse
import json

import pytest
import torch

from queryocc_pl.bench import queries as bench
from queryocc_pl.classes import TRAIN_CLASS_NAMES
from queryocc_pl.cli.bench import main
from queryocc_pl.supervision.temporal import assemble_window

SMALL = [
    "--frames",
    "3",
    "--points-per-frame",
    "400",
    "--queries",
    "2000",
    "--repeats",
    "1",
    "--vfm-dim",
    "4",
]


def _make_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    return parser.parse_args(argv)


def test_run_returns_the_json_keys() -> None:
    result = bench.run(_make_args(SMALL))
    assert {"ms_per_sample", "queries", "points", "peak_mem_mb", "threads"} <= set(result)
    assert result["queries"] == 2000
    assert result["points"] == 3 * 400
    assert result["threads"] == 1
    assert result["ms_per_sample"] > 0
    assert result["peak_mem_mb"] > 0
    json.dumps(result)  # serialisable


def test_cli_dispatch_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["queries", *SMALL]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["queries"] == 2000


def test_synthetic_scene_is_consistent_across_frames() -> None:
    clouds, poses, stamps = bench.make_frames(3, 2000, vfm_dim=0, seed=1)
    assert poses.dtype == torch.float64
    assert len(stamps) == 3
    window = assemble_window(clouds, poses, stamps, t0_position=1)
    # The ego stays on the ground and only yaws: ground hits stay on z = 0 in ego t0.
    ground = window.sem == TRAIN_CLASS_NAMES.index("driveable_surface")
    assert ground.float().mean().item() > 0.3
    assert window.points_ego[ground, 2].abs().max().item() < 1e-3
    # Origins: sensor 1.8 m up, 5 m apart along the driving direction (10 m/s, 2 Hz).
    origins = window.origins_ego[[0, 2000, 4000]]
    assert origins[:, 2].tolist() == pytest.approx([1.8] * 3, abs=1e-5)
    assert origins[2, 0].item() - origins[0, 0].item() == pytest.approx(10.0, abs=0.05)
    assert window.time_s.unique().tolist() == [-0.5, 0.0, 0.5]
