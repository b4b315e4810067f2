"""A rig log that does not follow the format fails at set-up with an InputFileError naming the
file (and the camera or line) and what was expected: one exported log, broken one way per test."""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from unittest import mock

import cv2
import numpy as np
import pytest
import yaml

from queryocc_pl.data.rig_log_datamodule import RigLogDataModule
from queryocc_pl.data.rig_log_index import KeyframeRules, build_rig_log_index
from queryocc_pl.errors import ConfigError, InputFileError, InputFileMissingError
from simtown.config import SimConfig
from simtown.export_rig import export_rig

CONFIG = SimConfig(
    scenes=1, frames=2, seed=1, val_scenes=0, image_width=64, image_height=36,
    lidar_azimuth_steps=64,
)  # fmt: skip
LOG = "scene-0000"


@pytest.fixture(scope="module")
def clean_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_rig(CONFIG, tmp_path_factory.mktemp("rig-clean"))


@pytest.fixture
def root(clean_root: Path, tmp_path: Path) -> Path:
    """A copy of the clean export, for one test to break."""
    out = tmp_path / "rig"
    shutil.copytree(clean_root, out)
    return out


def _index(root: Path) -> None:
    build_rig_log_index(root, None, KeyframeRules())


def _edit_rig(root: Path, edit: Callable[[dict], None]) -> Path:
    path = root / "logs" / LOG / "rig.yaml"
    rig = yaml.safe_load(path.read_text())
    edit(rig)
    path.write_text(yaml.safe_dump(rig, sort_keys=False))
    return path


def _edit_poses(root: Path, edit: Callable[[list[str]], None]) -> Path:
    path = root / "logs" / LOG / "poses.csv"
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("\n".join(lines) + "\n")
    return path


def _raises(root: Path, message: str) -> str:
    """The InputFileError that indexing ``root`` raises, checked to contain ``message``."""
    with pytest.raises(InputFileError) as info:
        _index(root)
    assert message in str(info.value), str(info.value)
    return str(info.value)


def test_the_clean_export_indexes(clean_root: Path) -> None:
    index = build_rig_log_index(clean_root, None, KeyframeRules())
    assert len(index.keyframes) == 2
    assert [c.channel for c in index.keyframes[0].cameras][:2] == ["CAM_FRONT", "CAM_FRONT_RIGHT"]


def test_unknown_and_missing_keys(root: Path) -> None:
    path = _edit_rig(root, lambda rig: rig["cameras"][1].update(focal_px=100.0))
    _raises(
        root, f"{path}: cameras[1] ('CAM_FRONT_RIGHT'): unknown key(s) ['focal_px'] (expected ["
    )
    path = _edit_rig(
        root, lambda rig: [rig["cameras"][1].pop(k) for k in ("focal_px", "height_px")]
    )
    _raises(root, f"{path}: cameras[1] ('CAM_FRONT_RIGHT'): missing key(s) ['height_px']")
    path = _edit_rig(root, lambda rig: rig.update(radar=[]))
    _raises(root, f"{path}: unknown key(s) ['radar'] (expected ['cameras', 'lidar'])")


def test_a_non_unit_quaternion(root: Path) -> None:
    def edit(rig: dict) -> None:
        rig["cameras"][3]["ego_SE3_cam"]["rotation_wxyz"][0] = 0.0  # a component lost

    path = _edit_rig(root, edit)
    message = _raises(root, f"{path}: cameras[3] ('CAM_BACK').ego_SE3_cam: rotation quaternion")
    assert "expected a unit quaternion (norm 1 +- 0.0001; refused, not normalised)" in message


def test_a_wrong_distortion_length(root: Path) -> None:
    def edit(rig: dict) -> None:
        rig["cameras"][0].update(model="opencv", distortion=[-0.1, 0.01, 0.0])

    path = _edit_rig(root, edit)
    _raises(
        root,
        f"{path}: cameras[0] ('CAM_FRONT'): model opencv takes 4 or 5 or 8 distortion "
        "coefficient(s) (k1 k2 p1 p2 [k3 [k4 k5 k6]] (OpenCV radial-tangential)), got 3",
    )


def test_poses_out_of_order(root: Path) -> None:
    path = _edit_poses(root, lambda lines: lines.insert(5, lines.pop(3)))
    _raises(root, f"{path}: line 6: timestamp_ns ")
    _raises(root, "rows must be in strictly increasing time")


def test_a_bad_pose_row_and_header(root: Path) -> None:
    def bad_quaternion(lines: list[str]) -> None:
        fields = lines[4].split(",")
        lines[4] = ",".join([*fields[:4], "0.5", "0.5", "0.0", "0.0"])

    path = _edit_poses(root, bad_quaternion)
    _raises(root, f"{path}: 1 rotation quaternion(s) are not unit")
    _raises(root, "['line 5'] have norm(s) [0.707107]")
    _edit_poses(root, lambda lines: lines.__setitem__(4, lines[4].replace(",", ";", 2)))
    _raises(root, f"{path}: line 5: expected an integer timestamp_ns and 7 numbers")
    _edit_poses(root, lambda lines: lines.__setitem__(0, "t,x,y,z,qw,qx,qy,qz"))
    _raises(root, f"{path}: line 1: header must be timestamp_ns,tx_m,ty_m,tz_m,qw,qx,qy,qz")


def test_an_image_of_another_size(root: Path) -> None:
    folder = root / "logs" / LOG / "cameras" / "CAM_BACK"
    first = sorted(folder.iterdir())[0]
    cv2.imwrite(str(first), np.zeros((18, 32, 3), np.uint8))
    rig = root / "logs" / LOG / "rig.yaml"
    _raises(
        root,
        f"{first}: image is 32x18 but {rig} gives camera 'CAM_BACK' width_px 64, height_px 36",
    )


def test_files_not_named_by_their_timestamp(root: Path) -> None:
    folder = root / "logs" / LOG / "cameras" / "CAM_FRONT"
    first = sorted(folder.iterdir())[0]
    first.rename(folder / "frame_0001.jpg")
    _raises(root, f"{folder / 'frame_0001.jpg'}: sensor files must be named <timestamp_ns>.jpg")


def test_a_missing_camera_folder_and_lidar_calibration(root: Path) -> None:
    shutil.rmtree(root / "logs" / LOG / "cameras" / "CAM_BACK_LEFT")
    with pytest.raises(InputFileMissingError, match=r"CAM_BACK_LEFT: missing; .*rig.yaml lists"):
        _index(root)
    shutil.copytree(
        root / "logs" / LOG / "cameras" / "CAM_BACK",
        root / "logs" / LOG / "cameras" / "CAM_BACK_LEFT",
    )
    path = _edit_rig(root, lambda rig: rig.pop("lidar"))
    _raises(root, f"{path}: {root / 'logs' / LOG / 'lidar'} holds sweeps but there is no 'lidar'")


def test_a_bad_sweep_is_named_when_read(root: Path) -> None:
    sweep = sorted((root / "logs" / LOG / "lidar").iterdir())[0]
    np.save(sweep, np.zeros((10, 2), np.float32))
    dm = RigLogDataModule(str(root), image_size=(32, 64), num_workers=0, val_logs=[LOG])
    dm.setup("fit")
    with pytest.raises(InputFileError, match=rf"^{sweep}: expected a float32 \(N, 3\+\) array"):
        dm.train_set[0]


def test_splits_json_naming_an_unknown_log(root: Path) -> None:
    (root / "splits.json").write_text(json.dumps({"train": [LOG], "val": ["scene-0009"]}))
    dm = RigLogDataModule(str(root), image_size=(32, 64), num_workers=0)
    with pytest.raises(InputFileError, match=r"splits.json: 'val' names log\(s\) \['scene-0009'\]"):
        dm.setup("fit")
    (root / "splits.json").write_text(json.dumps({"training": [LOG]}))
    with pytest.raises(
        InputFileError, match=r"expected an object with keys \['train', 'val', 'test'\]"
    ):
        dm.setup("fit")


def test_an_empty_log_list_says_so(root: Path) -> None:
    """Not "no keyframe within the sync tolerance": nothing was listed to keyframe."""
    (root / "splits.json").write_text(json.dumps({"train": [LOG], "val": []}))
    dm = RigLogDataModule(str(root), image_size=(32, 64), num_workers=0)
    with pytest.raises(ConfigError, match=r"\(val\): the stage's log list is empty") as info:
        dm.setup("fit")
    assert str(root / "splits.json") in str(info.value)
    assert "sync tolerance" not in str(info.value)


def test_queryocc_cli_exits_2_naming_the_file(
    root: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Through ``queryocc-cli fit --config configs/rig.yaml`` (in-process): one error line, no
    traceback."""
    from shipped_runs import CONFIGS

    from queryocc_pl.cli.main import main

    path = _edit_rig(root, lambda rig: rig["cameras"][0].update(distortion=[0.1]))
    args = [
        "queryocc-cli", "fit", "--config", str(CONFIGS / "rig.yaml"),
        f"--data.init_args.root={root}", f"--trainer.default_root_dir={root / 'out'}",
        "--trainer.logger=false", "--trainer.max_steps=1",
    ]  # fmt: skip
    with mock.patch.object(sys, "argv", args):
        try:
            code = main()
        except SystemExit as exit_info:
            code = exit_info.code
    err = capsys.readouterr().err
    assert code == 2, err[-3000:]
    assert "Traceback" not in err
    (line,) = [line for line in err.splitlines() if ": error: " in line]
    assert f"{path}: cameras[0] ('CAM_FRONT'): model pinhole takes 0 distortion" in line


def test_queryocc_sim_format_rig(tmp_path: Path) -> None:
    """``queryocc-sim --format rig [--distort]`` writes indexable logs; other parameters in the
    same folder are refused (exit 2)."""
    from simtown.cli import main as sim_main

    args = ["--format", "rig", "--out", str(tmp_path), "--scenes", "1", "--frames", "2"]
    args += ["--val-scenes", "0", "--image-size", "64", "36", "--lidar-azimuth-steps", "64"]
    assert sim_main([*args, "--distort"]) == 0
    index = build_rig_log_index(tmp_path, None, KeyframeRules())
    lenses = index.lenses[LOG]
    assert (lenses["CAM_FRONT"].model, lenses["CAM_BACK"].model) == ("opencv", "fisheye")
    assert len(index.keyframes) == 2
    assert sim_main(args) == 2  # pinhole over the distorted export: refused
