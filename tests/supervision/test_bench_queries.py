"""``queryocc-bench queries`` times the training path (``build_supervision``) on a consistent window."""

import argparse
import json

import pytest
import torch

from queryocc_pl.bench import queries as bench
from queryocc_pl.classes import TRAIN_CLASS_NAMES
from queryocc_pl.cli.bench import main

SMALL = [
    "--frames",
    "3",
    "--points-per-frame",
    "400",
    "--queries",
    "2000",
    "--repeats",
    "1",
    "--map-size",
    "96",
    "54",
    "--render-scale",
    "2",
]


def _make_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    return parser.parse_args(argv)


def test_run_returns_the_json_keys() -> None:
    result = bench.run(_make_args(SMALL))
    assert {"ms_per_sample", "queries", "points", "peak_mem_mb", "threads"} <= set(result)
    assert result["queries"] == 2000
    assert result["points"] == 3 * 400  # every frame gives its 400 subsampled points
    assert result["map_size"] == [96, 54]
    assert result["threads"] == 1
    assert result["ms_per_sample"] > 0
    json.dumps(result)  # serialisable


def test_cli_dispatch_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["queries", *SMALL]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["queries"] == 2000


def test_the_bench_runs_the_builder_training_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Not a copy beside it: the function the datasets call is the one timed."""
    from queryocc_pl.supervision import builder

    calls = []
    real = builder.build_supervision

    def spy(*args, **kwargs):
        calls.append(args[5])
        return real(*args, **kwargs)

    monkeypatch.setattr(bench, "build_supervision", spy)
    assert bench.build_supervision is spy  # the bench looks the builder up at call time
    bench.run(_make_args(SMALL))
    assert len(calls) == 2  # warm-up + 1 repeat
    assert calls[0].source == "pseudo"
    assert calls[0].n_queries == 2000


def _lifted_points_ego(frame, cam: int) -> torch.Tensor:
    """Every pixel of one camera's depth map in ego t0: a plain reference (pixel centres, z-depth,
    the camera's pose), independent of the builder's lifting."""
    depth = torch.from_numpy(frame.depth_m[cam].astype("float32"))
    h, w = depth.shape
    rows, cols = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
    k = frame.intrinsics[cam]
    points_cam = torch.stack(
        [(cols - k[0, 2]) / k[0, 0] * depth, (rows - k[1, 2]) / k[1, 1] * depth, depth], dim=-1
    ).reshape(-1, 3)
    ego_SE3_cam = frame.ego_SE3_cam[cam]
    return points_cam @ ego_SE3_cam[:3, :3].T + ego_SE3_cam[:3, 3]


def test_synthetic_window_is_consistent_in_ego_t0() -> None:
    frames = bench.make_window(3, (54, 96), render_scale=1, seed=1)
    assert [f.time_s for f in frames] == [-0.5, 0.0, 0.5]
    ground = TRAIN_CLASS_NAMES.index("driveable_surface")
    for frame in frames:
        # cameras 1.6 m above the ground, 5 m apart along the driving direction (10 m/s, 2 Hz)
        assert frame.ego_SE3_cam[:, 2, 3].tolist() == pytest.approx([1.6] * 6, abs=1e-4)
        fractions = []
        for cam in range(6):
            points = _lifted_points_ego(frame, cam)
            on_ground = torch.from_numpy(frame.semantics[cam].reshape(-1).astype("int64")) == ground
            fractions.append(on_ground.float().mean().item())
            # every frame's ground pixels land on z = 0 of ego t0: poses and maps agree
            # (rendered at full size here; float16 depth)
            assert points[on_ground, 2].abs().max().item() < 0.02
        assert min(fractions) > 0.0
        assert sum(fractions) / 6 > 0.2
    dx = frames[2].ego_SE3_cam[0, 0, 3] - frames[0].ego_SE3_cam[0, 0, 3]
    assert dx.item() == pytest.approx(10.0, abs=0.05)
    sky = frames[1].semantics[0] == bench.SKY_LABEL
    assert sky.any()
    assert (frames[1].depth_m[0][sky] == bench.SKY_DEPTH_M).all()
