"""``queryocc-import rosbag`` on the session simtown's scenes recorded as ROS bags (distorted
cameras; :func:`simtown.export_rosbag.rig_log_to_bag` from the rig export): the imported logs
equal the rig export they were recorded from, and RigLogDataModule reads them into the nuScenes
datamodule's samples of the same scenes (to the rig tests' tolerances). ROS 1, mcap and poses
from /tf give the same log; a rerun skips what exists; bad input exits 2 with one line."""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from rig_log_compare import (
    LOADER,
    assert_distorted_sample_matches,
    rosbag_import_arguments,
    session_config,
)
from shipped_runs import run_cli

from queryocc_pl.cli.import_bag import main
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.data.rig_log_datamodule import RigLogDataModule
from queryocc_pl.data.rig_log_files import read_poses_csv, read_rig_yaml
from simtown.export_rig import export_rig
from simtown.export_rosbag import image_topic, rig_log_to_bag

SCENES = {"scene-0000": "train", "scene-0001": "val"}
IMPORT_TIMEOUT_S = 120


@pytest.fixture
def summary_of(capsys: pytest.CaptureFixture[str]) -> Callable[..., dict]:
    """``run(args) -> summary``: in-process ``queryocc-import`` and its JSON summary."""

    def run(bag: Path, out: Path, *extra: str, odometry: bool = True) -> dict:
        capsys.readouterr()
        assert main(rosbag_import_arguments(bag, out, *extra, odometry=odometry)) == 0
        return json.loads(capsys.readouterr().out)

    return run


@pytest.fixture(scope="module")
def rig_root(simtown_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session simtown as distorted rig logs (what the bags are recorded from)."""
    config = session_config(simtown_root)
    return export_rig(config, tmp_path_factory.mktemp("rig-distorted"), distorted=True)


@pytest.fixture(scope="module")
def bags(rig_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One ROS 2 bag (sqlite3) per scene: ``bags/scene-NNNN/``."""
    out = tmp_path_factory.mktemp("bags")
    for scene in SCENES:
        rig_log_to_bag(rig_root / "logs" / scene, out / scene)
    return out


@pytest.fixture(scope="module")
def imported(bags: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Both bags imported by the console script (subprocess), into one root with splits."""
    root = tmp_path_factory.mktemp("imported")
    for scene, split in SCENES.items():
        result = run_cli(
            rosbag_import_arguments(bags / scene, root, "--split", split),
            timeout_s=IMPORT_TIMEOUT_S,
            script="queryocc-import",
        )
        assert result.returncode == 0, result.stderr[-2000:]
        summary = json.loads(result.stdout)
        assert summary["images_written"] == 4 * 6  # keyframes x cameras
        assert summary["sweeps_written"] == 7  # 4 keyframes, one sweep between each two
        assert (summary["images_skipped"], summary["sweeps_skipped"]) == (0, 0)
    return root


def _assert_same_log(got: Path, expected: Path, atol: float = 1e-6) -> None:
    """Two rig logs: calibration and poses to ``atol``, the very same image and sweep files."""
    a, b = read_rig_yaml(expected / "rig.yaml"), read_rig_yaml(got / "rig.yaml")
    assert a.camera_names() == b.camera_names()
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        assert (cb.lens.model, cb.lens.width_px, cb.lens.height_px) == (
            ca.lens.model,
            ca.lens.width_px,
            ca.lens.height_px,
        )
        np.testing.assert_allclose(cb.lens.intrinsics, ca.lens.intrinsics, rtol=0, atol=atol)
        np.testing.assert_allclose(cb.lens.distortion, ca.lens.distortion, rtol=0, atol=atol)
        np.testing.assert_allclose(cb.ego_SE3_cam, ca.ego_SE3_cam, rtol=0, atol=atol)
    assert a.ego_SE3_lidar is not None
    assert b.ego_SE3_lidar is not None
    np.testing.assert_allclose(b.ego_SE3_lidar, a.ego_SE3_lidar, rtol=0, atol=atol)
    (ta, pa), (tb, pb) = read_poses_csv(expected / "poses.csv"), read_poses_csv(got / "poses.csv")
    np.testing.assert_array_equal(tb, ta)
    np.testing.assert_allclose(pb, pa, rtol=0, atol=atol)
    files = sorted(p.relative_to(expected) for p in expected.rglob("*.jpg"))
    assert files == sorted(p.relative_to(got) for p in got.rglob("*.jpg"))
    assert len(files) == 4 * 6
    for name in files:
        assert (got / name).read_bytes() == (expected / name).read_bytes(), name
    sweeps = sorted(p.relative_to(expected) for p in expected.rglob("*.npy"))
    assert sweeps == sorted(p.relative_to(got) for p in got.rglob("*.npy"))
    for name in sweeps:
        np.testing.assert_array_equal(np.load(got / name), np.load(expected / name))


def test_the_import_equals_the_rig_export(rig_root: Path, imported: Path) -> None:
    for scene in SCENES:
        _assert_same_log(imported / "logs" / scene, rig_root / "logs" / scene)
    assert json.loads((imported / "splits.json").read_text()) == {
        "train": ["scene-0000"],
        "val": ["scene-0001"],
    }
    models = {
        c.name: c.lens.model for c in read_rig_yaml(imported / "logs/scene-0000/rig.yaml").cameras
    }
    assert (models["CAM_FRONT"], models["CAM_BACK"]) == ("opencv", "fisheye")


def test_imported_logs_give_the_nuscenes_samples(simtown_root: Path, imported: Path) -> None:
    nuscenes = NuScenesDataModule(str(simtown_root), version="v1.0-simtown", **LOADER)
    rig = RigLogDataModule(str(imported), **LOADER)
    nuscenes.setup("fit")
    rig.setup("fit")
    for stage in ("train_set", "val_set"):
        reference, got = getattr(nuscenes, stage), getattr(rig, stage)
        assert len(got) == len(reference) == 4  # the same keyframes
        for i in range(len(reference)):
            scene = "scene-0001" if stage == "val_set" else "scene-0000"
            info = reference.index.keyframes[reference.items[i]]
            assert got[i].token == f"{scene}/{info.timestamp_us * 1000}"
            assert_distorted_sample_matches(reference[i], got[i])


@pytest.mark.parametrize("kind", ["ros1", "mcap", "poses-from-tf"])
def test_ros1_mcap_and_tf_poses_give_the_same_log(
    kind: str, rig_root: Path, bags: Path, tmp_path: Path, summary_of: Callable[..., dict]
) -> None:
    log = rig_root / "logs" / "scene-0000"
    if kind == "ros1":
        bag = rig_log_to_bag(log, tmp_path / "scene-0000.bag", ros_version=1)
    elif kind == "mcap":
        bag = rig_log_to_bag(log, tmp_path / "scene-0000", storage="mcap")
        assert list(bag.glob("*.mcap"))
    else:
        bag = bags / "scene-0000"
    summary = summary_of(bag, tmp_path / "root", odometry=kind != "poses-from-tf")
    assert summary["log"] == str(tmp_path / "root" / "logs" / "scene-0000")
    _assert_same_log(tmp_path / "root" / "logs" / "scene-0000", log)


def test_a_rerun_skips_what_exists_and_writes_what_is_missing(
    bags: Path, imported: Path, tmp_path: Path, summary_of: Callable[..., dict]
) -> None:
    root = tmp_path / "root"
    shutil.copytree(imported / "logs" / "scene-0000", root / "logs" / "scene-0000")
    summary = summary_of(bags / "scene-0000", root)
    assert summary["images_written"] == summary["sweeps_written"] == 0
    assert (summary["images_skipped"], summary["sweeps_skipped"], summary["poses"]) == (24, 7, 31)
    # a run killed part way: the missing files only are written, the same bytes
    log = root / "logs" / "scene-0000"
    removed = sorted(log.glob("cameras/CAM_BACK/*.jpg"))[:3] + sorted(log.glob("lidar/*.npy"))[:2]
    for path in removed:
        path.unlink()
    (log / "poses.csv").unlink()
    summary = summary_of(bags / "scene-0000", root)
    assert (summary["images_written"], summary["images_skipped"]) == (3, 21)
    assert (summary["sweeps_written"], summary["sweeps_skipped"]) == (2, 5)
    _assert_same_log(log, imported / "logs" / "scene-0000", atol=0.0)


def _errors(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one stderr line of a ``queryocc-import`` run that exits 2."""
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


def test_a_missing_topic_exits_2_naming_the_topics(bags: Path, tmp_path: Path) -> None:
    args = rosbag_import_arguments(bags / "scene-0000", tmp_path / "root")
    args[args.index(f"{image_topic('CAM_BACK')}=CAM_BACK")] = "/CAM_REAR/image_raw/compressed"
    result = run_cli(args, timeout_s=IMPORT_TIMEOUT_S, script="queryocc-import")
    assert result.returncode == 2
    (line,) = result.stderr.splitlines()
    assert line.startswith(
        "queryocc-import rosbag: error: topic '/CAM_REAR/image_raw/compressed' (camera "
        "'CAM_REAR') is not in "
    )
    for topic in ("/tf_static", "/odom (nav_msgs/Odometry)", "/CAM_BACK/camera_info"):
        assert topic in line
    assert not (tmp_path / "root" / "logs").exists()  # refused before writing


def test_bad_calibration_and_frames_exit_2(
    bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, out = bags / "scene-0000", tmp_path / "root"
    args = rosbag_import_arguments(bag, out)
    cameras = args.index("--cameras")
    args[cameras + 1] = "/CAM_FRONT/image_raw/compressed=front"
    err = _errors([*args, "--camera-info", *["/CAM_FRONT/info"] * 6], capsys)
    assert "no CameraInfo for camera 'front' (/CAM_FRONT/image_raw/compressed): topic " in err
    assert "CameraInfo topics there: ['/CAM_BACK/camera_info'," in err
    err = _errors([*args, "--base-frame", "base_footprint"], capsys)
    assert "no tf chain from base frame 'base_footprint' to 'CAM_FRONT_optical_frame'" in err
    assert "not connected to it: ['CAM_BACK', 'CAM_BACK_LEFT'," in err
    err = _errors(rosbag_import_arguments(tmp_path / "nothing", out), capsys)
    assert err == f"queryocc-import rosbag: error: bag not found: {tmp_path / 'nothing'}\n"
    (tmp_path / "not-a-bag").mkdir()
    err = _errors(rosbag_import_arguments(tmp_path / "not-a-bag", out), capsys)
    assert "not-a-bag: not a ROS 1 .bag or a rosbag2 folder" in err
    assert not (out / "logs").exists()


def test_without_rosbags_it_says_how_to_install_it(
    bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # import raises ImportError
    err = _errors(rosbag_import_arguments(bags / "scene-0000", tmp_path / "root"), capsys)
    assert "needs the rosbags package" in err
    assert "pip install 'queryocc-pl[rosbag]'" in err


def test_queryocc_import_prints_its_version(capsys: pytest.CaptureFixture[str]) -> None:
    from queryocc_pl import __version__

    script = str(Path(sys.executable).parent / "queryocc-import")
    with mock.patch.object(sys, "argv", [script]), pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code in (0, None)
    assert capsys.readouterr().out.strip() == f"queryocc-import {__version__} (queryocc_pl)"
