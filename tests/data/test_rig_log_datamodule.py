"""RigLogDataModule on simtown's scenes written as rig logs, against the nuScenes datamodule on
the same scenes (the session simtown): the pinhole export gives the very same samples; the
distorted export, undistorted on loading, the same images to interpolation error.

Also the keyframing of an unsynchronised rig made by hand: cameras of different rates, sizes and
formats, a dropped image, poses interpolated at each image time."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from rig_log_compare import (
    LOADER,
    NUSCENES_ONLY,
    SUPERVISION,
    assert_distorted_sample_matches,
    border_error,
    nuscenes_image,
    session_config,
)
from scipy.spatial.transform import Rotation

from queryocc_pl.data.image_transform import read_rgb
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.data.rig_log_datamodule import RigLogDataModule
from queryocc_pl.data.rig_log_files import read_rig_yaml
from queryocc_pl.data.rig_log_index import KeyframeRules, build_rig_log_index
from simtown.export_rig import export_rig


@pytest.fixture(scope="module")
def rig_root(simtown_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_rig(session_config(simtown_root), tmp_path_factory.mktemp("rig"))


@pytest.fixture(scope="module")
def distorted_root(simtown_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    config = session_config(simtown_root)
    return export_rig(config, tmp_path_factory.mktemp("rig-distorted"), distorted=True)


def _both(simtown_root: Path, root: Path) -> tuple[NuScenesDataModule, RigLogDataModule]:
    nuscenes = NuScenesDataModule(str(simtown_root), version="v1.0-simtown", **LOADER)
    rig = RigLogDataModule(str(root), **LOADER)
    nuscenes.setup("fit")
    rig.setup("fit")
    return nuscenes, rig


def test_the_export_copies_the_nuscenes_jpeg_bytes(simtown_root: Path, rig_root: Path) -> None:
    images = sorted((rig_root / "logs").rglob("*.jpg"))
    assert len(images) == 2 * 4 * 6  # scenes x keyframes x cameras
    for image in images:
        assert image.read_bytes() == nuscenes_image(simtown_root, image).read_bytes(), image
    assert json.loads((rig_root / "splits.json").read_text()) == {
        "train": ["scene-0000"],
        "val": ["scene-0001"],
    }
    sweeps = sorted((rig_root / "logs" / "scene-0000" / "lidar").glob("*.npy"))
    assert len(sweeps) == 7  # 4 keyframes, one sweep between each two
    assert np.load(sweeps[0]).dtype == np.float32


def test_pinhole_rig_logs_give_the_nuscenes_samples(simtown_root: Path, rig_root: Path) -> None:
    nuscenes, rig = _both(simtown_root, rig_root)
    for stage in ("train_set", "val_set"):
        reference, got = getattr(nuscenes, stage), getattr(rig, stage)
        assert len(got) == len(reference) == 4  # the same keyframes
        for i in range(len(reference)):
            a, b = reference[i], got[i]
            scene = "scene-0001" if stage == "val_set" else "scene-0000"
            assert b.token == f"{scene}/{_keyframe_ns(reference, i)}"
            for field in dataclasses.fields(a):
                va, vb = getattr(a, field.name), getattr(b, field.name)
                if field.name in NUSCENES_ONLY:
                    assert vb is None, field.name
                elif isinstance(va, torch.Tensor):
                    assert (va.shape, va.dtype) == (vb.shape, vb.dtype), field.name
                    if field.name in ("ego_SE3_cam", "intrinsics", "cam_time_s"):
                        torch.testing.assert_close(vb, va, rtol=0, atol=1e-5, msg=field.name)
                    else:  # images, queries and targets: bit for bit
                        assert torch.equal(va, vb), field.name
                elif field.name not in ("dataset", "token"):
                    assert va == vb, field.name
            assert a.queries.shape[0] > 1000
            assert a.images.abs().sum() > 0


def _keyframe_ns(dataset: object, i: int) -> int:
    """The keyframe time (ns) of item ``i`` of a nuScenes dataset."""
    info = dataset.index.keyframes[dataset.items[i]]  # type: ignore[attr-defined]
    return info.timestamp_us * 1000


def test_poses_and_calibration_match_the_nuscenes_index(simtown_root: Path, rig_root: Path) -> None:
    nuscenes, rig = _both(simtown_root, rig_root)
    for a, b in zip(nuscenes.train_set.index.keyframes, rig.train_set.index.keyframes, strict=True):
        np.testing.assert_allclose(b.world_SE3_ego, a.global_SE3_ego, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.lidar_world_SE3_ego, a.global_SE3_ego, rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            rig.train_set.index.ego_SE3_lidar["scene-0000"], a.ego_SE3_lidar, rtol=0, atol=1e-12
        )
        for ca, cb in zip(a.cameras, b.cameras, strict=True):
            assert (cb.channel, cb.timestamp_us) == (ca.channel, ca.timestamp_us)
            assert (cb.width_px, cb.height_px) == (ca.width_px, ca.height_px) == (160, 90)
            np.testing.assert_allclose(cb.world_SE3_ego, ca.world_SE3_ego, rtol=0, atol=1e-9)
            np.testing.assert_allclose(cb.ego_SE3_cam, ca.ego_SE3_cam, rtol=0, atol=1e-12)
            np.testing.assert_allclose(cb.intrinsics, ca.intrinsics, rtol=0, atol=1e-12)


def test_distorted_rig_logs_undistort_to_the_nuscenes_images(
    simtown_root: Path, distorted_root: Path
) -> None:
    """Measured at 160x90 (4 px from the borders, 0..255): mean error 1.1-6.6 per image, the
    error of two bilinear resamplings (render -> lens -> pinhole) and a second JPEG encoding
    on simtown's hard edges; a half-pixel shift of the result costs more in every image (the
    pinhole is registered to a fraction of a pixel)."""
    log = distorted_root / "logs" / "scene-0000"
    calibration = read_rig_yaml(log / "rig.yaml")
    models = {c.name: c.lens.model for c in calibration.cameras}
    assert models["CAM_FRONT"] == "opencv"
    assert models["CAM_BACK"] == "fisheye"
    for cam in calibration.cameras:
        for image in sorted((log / "cameras" / cam.name).glob("*.jpg")):
            recorded = read_rgb(image)
            reference = read_rgb(nuscenes_image(simtown_root, image))
            undistorted = cam.lens.undistort(recorded)
            error = border_error(undistorted, reference)
            assert error < 8.0, (image, error)
            # the lens did move the pixels: the recorded image is 1.5-2.5x further off
            assert border_error(recorded, reference) > 1.3 * error, image
            for shift in (-0.5, 0.5):
                assert border_error(undistorted, reference, shift) > error, (image, shift)


def test_distorted_samples_keep_the_geometry(simtown_root: Path, distorted_root: Path) -> None:
    nuscenes, rig = _both(simtown_root, distorted_root)
    assert_distorted_sample_matches(nuscenes.train_set[1], rig.train_set[1])


# ------------------------------------------------------------------ a hand-made, unsynchronised rig
BASE_NS = 1_000_000_000_000_000_000


def _write_image(path: Path, width_px: int, height_px: int, value: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((height_px, width_px, 3), value, np.uint8))


def _camera(name: str, width_px: int, height_px: int, yaw_deg: float = 0.0) -> dict:
    """A pinhole camera of ``rig.yaml`` looking along ``yaw_deg`` (ego z up, x forward)."""
    # camera axes (x right, y down, z forward) -> ego axes (x forward, y left, z up)
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    yaw = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    x, y, z, w = Rotation.from_matrix(yaw @ level).as_quat()
    return {
        "name": name,
        "model": "pinhole",
        "width_px": width_px,
        "height_px": height_px,
        "intrinsics": [100.0, 100.0, width_px / 2, height_px / 2],
        "distortion": [],
        "ego_SE3_cam": {
            "translation_m": [1.0, 0.0, 1.5],
            "rotation_wxyz": [float(v) for v in (w, x, y, z)],
        },
    }


def make_hand_log(root: Path, drop_side_image: int | None = None) -> Path:
    """A 2 s log: ``front`` 160x90 JPEG at 20 Hz, ``side`` 60x80 PNG at 10 Hz 13 ms late,
    a 10 Hz lidar 4 ms early, poses at 100 Hz of a constant 10 m/s drive turning 0.2 rad/s."""
    log = root / "logs" / "drive"
    cameras = [_camera("front", 160, 90), _camera("side", 60, 80, yaw_deg=90.0)]
    rig = {
        "cameras": cameras,
        "lidar": {
            "ego_SE3_lidar": {"translation_m": [0.0, 0.0, 1.8], "rotation_wxyz": [1, 0, 0, 0]}
        },
    }
    log.mkdir(parents=True)
    (log / "rig.yaml").write_text(yaml.safe_dump(rig, sort_keys=False))
    for i in range(40):
        _write_image(log / "cameras" / "front" / f"{BASE_NS + i * 50_000_000}.jpg", 160, 90, 100)
    for i in range(20):
        if i != drop_side_image:
            t_ns = BASE_NS + i * 100_000_000 + 13_000_000
            _write_image(log / "cameras" / "side" / f"{t_ns}.png", 60, 80, 150)
    (log / "lidar").mkdir()
    rng = np.random.default_rng(0)
    for i in range(20):
        points = rng.uniform(-20, 20, (500, 4)).astype(np.float32)
        np.save(log / "lidar" / f"{BASE_NS + i * 100_000_000 + 96_000_000}.npy", points)
    rows = ["timestamp_ns,tx_m,ty_m,tz_m,qw,qx,qy,qz"]
    for i in range(-1, 212):
        t_s = i * 0.01
        yaw = 0.2 * t_s
        rows.append(
            f"{BASE_NS + i * 10_000_000},{10.0 * t_s},{0.5},{0.0},"
            f"{np.cos(yaw / 2)!r},0.0,0.0,{np.sin(yaw / 2)!r}"
        )
    (log / "poses.csv").write_text("\n".join(rows) + "\n")
    return root


def test_unsynchronised_cameras_of_two_sizes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = make_hand_log(tmp_path, drop_side_image=6)
    with caplog.at_level(logging.WARNING):
        index = build_rig_log_index(root, None, KeyframeRules(keyframe_hz=2.0))
    # lidar reference (default): sweeps at 0.096 + 0.1 k s, every 5th at 2 Hz: 4 keyframes;
    # the side image 6 (0.613 s) was the one of the keyframe at 0.596 s: dropped, one warning
    times_s = [(k.timestamp_ns - BASE_NS) / 1e9 for k in index.keyframes]
    assert times_s == pytest.approx([0.096, 1.096, 1.596])
    (warning,) = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert warning == (
        "rig log drive: 1 of 4 keyframe(s) dropped: no image of 'side' within 50.0 ms (1)"
    )
    key = index.keyframes[0]
    front, side = key.cameras
    # nearest images: front (20 Hz) at 0.100 s, side (10 Hz, +13 ms) at 0.113 s
    assert (front.timestamp_us, side.timestamp_us) == (
        (BASE_NS + 100_000_000) // 1000,
        (BASE_NS + 113_000_000) // 1000,
    )
    assert (front.width_px, front.height_px, side.width_px, side.height_px) == (160, 90, 60, 80)
    assert side.filename.endswith(".png")
    for cam, t_s in ((front, 0.100), (side, 0.113), (None, 0.096)):
        pose = key.world_SE3_ego if cam is None else cam.world_SE3_ego
        # the drive itself at that time (linear in position and in yaw: interpolation is exact)
        np.testing.assert_allclose(pose[:3, 3], [10.0 * t_s, 0.5, 0.0], atol=1e-9)
        expected = np.array(
            [[np.cos(0.2 * t_s), -np.sin(0.2 * t_s)], [np.sin(0.2 * t_s), np.cos(0.2 * t_s)]]
        )
        np.testing.assert_allclose(pose[:2, :2], expected, atol=1e-12)


def test_a_camera_reference_and_a_tolerance(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = make_hand_log(tmp_path)
    rules = KeyframeRules(keyframe_hz=2.0, reference="side", require_lidar=False)
    index = build_rig_log_index(root, None, rules)
    assert len(index.keyframes) == 4  # side images 0, 5, 10, 15
    assert index.keyframes[1].lidar_filename is None  # the lidar takes no part
    # a 5 ms tolerance: the 10 Hz lidar (4 ms early on the 0.1 s grid) and the front camera
    # (on the 50 ms grid, 13 ms from the side camera) are never that close: every keyframe drops
    tight = KeyframeRules(keyframe_hz=2.0, reference="side", sync_tolerance_s=0.005)
    with caplog.at_level(logging.WARNING):
        assert build_rig_log_index(root, None, tight).keyframes == []
    assert "4 of 4 keyframe(s) dropped: no image of 'front' within 5.0 ms (4)" in caplog.text
    with pytest.raises(ValueError, match=r"reference='rear' is not a camera of .*rig.yaml"):
        build_rig_log_index(root, None, KeyframeRules(reference="rear"))


def test_datamodule_splits_from_the_lists_or_every_log(tmp_path: Path) -> None:
    root = make_hand_log(tmp_path)
    sup = dataclasses.replace(SUPERVISION, offsets=(0,))
    dm = RigLogDataModule(str(root), image_size=(48, 96), supervision=sup, num_workers=0)
    dm.setup("fit")  # no splits.json: every log for both stages (with a warning)
    sample = dm.train_set[0]
    assert sample.images.shape == (2, 3, 48, 96)  # two sizes, one network input
    assert sample.intrinsics[1, 0, 0] == pytest.approx(100.0 * 96 / 60)  # the portrait one covers
    (root / "splits.json").write_text(json.dumps({"train": ["drive"], "val": []}))
    dm = RigLogDataModule(str(root), image_size=(48, 96), supervision=sup, val_logs=["drive"])
    dm.setup("validate")
    assert len(dm.val_set) == 4


def test_keyframes_beyond_the_poses_are_dropped(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = make_hand_log(tmp_path)
    poses = root / "logs" / "drive" / "poses.csv"
    lines = poses.read_text().splitlines()
    poses.write_text("\n".join(lines[:162]) + "\n")  # poses up to 1.59 s
    with caplog.at_level(logging.WARNING):
        index = build_rig_log_index(root, None, KeyframeRules(keyframe_hz=2.0))
    # the keyframe at 1.596 s (and its images at 1.600 s and 1.613 s) is past the poses
    assert len(index.keyframes) == 3
    assert "1 of 4 keyframe(s) dropped: a time outside poses.csv's span (1)" in caplog.text
