from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from queryocc_pl.classes import OCC3D_CLASS_NAMES, TRAIN_CLASS_NAMES
from queryocc_pl.cli.prep import main
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels.gaussianflowocc import (
    DEPTH_CAMERA_ORDER,
    GFO_SEMANTIC_TO_TRAIN,
    SEMANTICS_CAMERA_ORDER,
    semantic_lookup,
)
from queryocc_pl.supervision import lift_depth_map

from .conftest import SAMPLE_ROOT, SAMPLE_TOKEN, VERSION

SCENE = "scene-0061"
#: Per camera (in *their semantics order*) the Occ3D id filling the image: car, driveable,
#: vegetation, background (0), other_flat (12) and "no detection" (-1).
SEM_FILL = (4, 11, 16, 0, 12, -1)


def _make_gfo_fixture(root: Path) -> tuple[Path, Path]:
    """GaussianFlowOcc's layout for the real sample, each camera with its own known pattern."""
    depth_dir, sem_dir = root / "metric_3d_nusc", root / "grounded_sam_nusc"
    (depth_dir / SCENE).mkdir(parents=True)
    (sem_dir / SCENE).mkdir(parents=True)
    depth = np.empty((6, 900, 1600), dtype=np.float16)
    for k in range(6):  # camera k of their depth order: 10 + k metres, a row gradient of 1 cm/row
        depth[k] = 10.0 + k + 0.01 * (np.arange(900)[:, None] // 100)
    semantics = np.empty((6, 900, 1600), dtype=np.int8)
    for k, value in enumerate(SEM_FILL):
        semantics[k] = value
        semantics[k, :10, :10] = 7  # a pedestrian patch top-left of every camera
    np.save(depth_dir / SCENE / f"{SAMPLE_TOKEN}.npy", depth)
    np.save(sem_dir / SCENE / f"{SAMPLE_TOKEN}.npy", semantics)
    return depth_dir, sem_dir


def _argv(out: Path, *extra: str) -> list[str]:
    base = ["import", "gaussianflowocc", "--dataroot", str(SAMPLE_ROOT), "--version", VERSION]
    return [*base, "--out", str(out), "--no-progress", *extra]


def test_class_table_maps_occ3d_ids_and_drops_background() -> None:
    assert GFO_SEMANTIC_TO_TRAIN[4] == TRAIN_CLASS_NAMES.index("car") == 3
    assert GFO_SEMANTIC_TO_TRAIN[1] == TRAIN_CLASS_NAMES.index("barrier") == 0
    assert GFO_SEMANTIC_TO_TRAIN[16] == 14
    assert GFO_SEMANTIC_TO_TRAIN[0] == GFO_SEMANTIC_TO_TRAIN[12] == GFO_SEMANTIC_TO_TRAIN[-1] == 255
    for occ3d in range(1, 17):
        if occ3d != 12:
            assert TRAIN_CLASS_NAMES[GFO_SEMANTIC_TO_TRAIN[occ3d]] == OCC3D_CLASS_NAMES[occ3d]
    table = semantic_lookup()
    assert table[np.array([-1, 0, 7], dtype=np.int8).view(np.uint8)].tolist() == [255, 255, 6]
    assert DEPTH_CAMERA_ORDER[1] == SEMANTICS_CAMERA_ORDER[0] == "CAM_FRONT"


def test_import_reorders_cameras_maps_classes_and_lifts(tmp_path, real_selection, capsys) -> None:
    depth_dir, sem_dir = _make_gfo_fixture(tmp_path / "gfo")
    out = tmp_path / "cache"
    argv = _argv(out, "--depth-dir", str(depth_dir), "--semantics-dir", str(sem_dir))
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["processed"], summary["entries"]) == (1, {"depth": 6, "semantics": 6})
    cache = PseudoLabelCache(out)
    assert cache.layout == "shuffled"  # the training layout: samples read only their pixels
    assert cache.path("depth", real_selection.images[0].rel).is_file()
    assert cache.path("depth", real_selection.images[0].rel).name.endswith(".shuffled.npy")
    for record in real_selection.images:
        channel = record.camera.channel
        depth = cache.read_depth(record.rel)
        assert depth.shape == (900, 1600)
        expected = 10.0 + DEPTH_CAMERA_ORDER.index(channel)
        assert depth[0, 0] == pytest.approx(expected)
        assert depth[899, 0] == pytest.approx(expected + 0.08, abs=0.01)
        labels = cache.read_semantics(record.rel)
        fill = GFO_SEMANTIC_TO_TRAIN[SEM_FILL[SEMANTICS_CAMERA_ORDER.index(channel)]]
        assert labels[500, 800] == fill, channel
        assert labels[5, 5] == TRAIN_CLASS_NAMES.index("pedestrian")
    front = real_selection.images[0]
    assert front.camera.channel == "CAM_FRONT"
    assert cache.read_semantics(front.rel)[500, 800] == TRAIN_CLASS_NAMES.index("car")
    # The supervision code reads the imported entries: constant z-depth -> points at z = 11 m.
    cam = front.camera
    cloud = lift_depth_map(
        cache.read_depth(front.rel),
        torch.from_numpy(cam.intrinsics).float(),
        torch.eye(4),
        semantics=cache.read_semantics(front.rel),
        pixel_stride=50,
    )
    assert cloud.points_ego.shape == (18 * 32, 3)
    assert torch.all(cloud.points_ego[:, 2] >= 11.0 - 1e-3)
    assert torch.all(cloud.points_ego[:, 2] < 11.1)
    assert int((cloud.sem == TRAIN_CLASS_NAMES.index("car")).sum()) == 18 * 32 - 1
    # A rerun skips the sample.
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 1


def test_import_scale_and_errors(tmp_path, capsys) -> None:
    depth_dir, sem_dir = _make_gfo_fixture(tmp_path / "gfo")
    out = tmp_path / "cache"
    assert main(_argv(out, "--semantics-dir", str(sem_dir), "--scale", "0.25")) == 0
    capsys.readouterr()
    labels = PseudoLabelCache(out).read_semantics(
        "samples/CAM_BACK/n015-2018-07-24-11-22-45+0800__CAM_BACK__1532402927637525.jpg"
    )
    assert labels.shape == (225, 400)
    assert labels[100, 200] == 255

    assert main(_argv(tmp_path / "c2")) == 2
    assert "--depth-dir and/or --semantics-dir" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(_argv(tmp_path / "c3", "--depth-dir", str(empty))) == 2
    assert f"{SCENE}/{SAMPLE_TOKEN}.npy" in capsys.readouterr().err
    assert main(_argv(tmp_path / "c3", "--depth-dir", str(empty), "--skip-missing")) == 0
    assert json.loads(capsys.readouterr().out)["missing"] == 1
    np.save(depth_dir / SCENE / f"{SAMPLE_TOKEN}.npy", np.zeros((6, 450, 800), dtype=np.float16))
    assert main(_argv(tmp_path / "c4", "--depth-dir", str(depth_dir))) == 2
    assert "expected (6, 900, 1600)" in capsys.readouterr().err
    np.save(sem_dir / SCENE / f"{SAMPLE_TOKEN}.npy", np.full((6, 900, 1600), 40, dtype=np.int8))
    assert main(_argv(tmp_path / "c5", "--semantics-dir", str(sem_dir))) == 2
    assert "outside GaussianFlowOcc's -1..16" in capsys.readouterr().err
