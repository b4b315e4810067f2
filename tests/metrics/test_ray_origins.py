"""RayIoU origins from poses and through a devkit-like object; the Occ3D labels.npz reader."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from queryocc_pl.formats.occ3d import (
    load_occ3d_labels,
    rayiou_origins_from_poses,
    select_ray_origins,
)
from queryocc_pl.metrics.ray_origins import rayiou_origins

LIDAR_IN_EGO_M = (0.98, 0.0, 1.84)
SAMPLE_LABELS = (
    Path(__file__).resolve().parents[1]
    / "data/occ3d-sample/gts/scene-1077/29796060110c4163b07f06eff4af0753/labels.npz"
)


def _yaw_quaternion_wxyz(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _yaw_pose(yaw: float, translation) -> np.ndarray:
    pose = np.eye(4)
    pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    pose[:3, 3] = translation
    return pose


def _make_drive(n: int = 20, step_m: float = 5.0, yaw: float = 0.1):
    """Ego driving straight, heading ``yaw``, one keyframe every ``step_m``; lidar yawed 90 deg."""
    global_SE3_ego = np.stack(
        [
            _yaw_pose(yaw, (100 + i * step_m * math.cos(yaw), 50 + i * step_m * math.sin(yaw), 3.0))
            for i in range(n)
        ]
    )
    ego_SE3_lidar = np.stack([_yaw_pose(math.pi / 2, LIDAR_IN_EGO_M)] * n)
    return global_SE3_ego, ego_SE3_lidar


class _FakeNuScenes:
    """Just the devkit tables that ``rayiou_origins`` reads, built from the drive's poses."""

    def __init__(self, global_SE3_ego: np.ndarray, yaw: float) -> None:
        self.tables: dict[tuple[str, str], dict] = {}
        n = len(global_SE3_ego)
        self.tables[("scene", "sc")] = {"name": "scene-x", "first_sample_token": "s0"}
        for i in range(n):
            self.tables[("sample", f"s{i}")] = {
                "scene_token": "sc",
                "data": {"LIDAR_TOP": f"l{i}", "CAM_FRONT": f"c{i}"},
                "next": f"s{i + 1}" if i + 1 < n else "",
            }
            self.tables[("sample_data", f"l{i}")] = {
                "calibrated_sensor_token": f"cs{i}",
                "ego_pose_token": f"ep{i}",
            }
            self.tables[("calibrated_sensor", f"cs{i}")] = {
                "translation": list(LIDAR_IN_EGO_M),
                "rotation": _yaw_quaternion_wxyz(math.pi / 2),
            }
            self.tables[("ego_pose", f"ep{i}")] = {
                "translation": list(global_SE3_ego[i, :3, 3]),
                "rotation": _yaw_quaternion_wxyz(yaw),
            }

    def get(self, table: str, token: str) -> dict:
        return self.tables[(table, token)]


def test_origins_of_a_straight_drive():
    global_SE3_ego, ego_SE3_lidar = _make_drive()
    origins = rayiou_origins_from_poses(5, global_SE3_ego, ego_SE3_lidar)
    # Keyframes 0..12 are within 39 m (frame 13 would be at x = 40.98 m); 8 of the 13 are kept.
    kept = np.round(np.linspace(0, 12, 8)).astype(np.int64)
    assert kept.tolist() == [0, 2, 3, 5, 7, 9, 10, 12]
    expected = np.array([[5.0 * (i - 5) + 0.98, 0.0, 1.84] for i in kept])
    assert origins.dtype == np.float64
    assert origins.shape == (8, 3)
    np.testing.assert_allclose(origins, expected, atol=2e-5)  # float32 step in the lidar frame
    # The reference keyframe itself is exactly the lidar position in its ego frame.
    np.testing.assert_array_equal(origins[3], np.array(LIDAR_IN_EGO_M))


def test_filter_and_selection():
    candidates = np.array([[x, y, 1.8] for x, y in [(0, 0), (38.9, 0), (39.0, 0), (0, -39.5)]])
    np.testing.assert_array_equal(select_ray_origins(candidates), candidates[:2])
    many = np.stack([np.array([float(i), 0.0, 1.8]) for i in range(10)])
    np.testing.assert_array_equal(select_ray_origins(many)[:, 0], [0, 1, 3, 4, 5, 6, 8, 9])
    assert select_ray_origins(many[:5]).shape == (5, 3)
    with pytest.raises(ValueError, match=r"expected shape \(n, 3\)"):
        select_ray_origins(np.zeros((4, 2)))


def test_devkit_path_equals_pose_path():
    yaw = 0.1
    global_SE3_ego, ego_SE3_lidar = _make_drive(yaw=yaw)
    nusc = _FakeNuScenes(global_SE3_ego, yaw)
    origins = rayiou_origins(nusc, "s5")  # type: ignore[arg-type]
    assert isinstance(origins, torch.Tensor)
    assert origins.dtype == torch.float64
    expected = rayiou_origins_from_poses(5, global_SE3_ego, ego_SE3_lidar)
    np.testing.assert_allclose(origins.numpy(), expected, atol=1e-9)
    assert rayiou_origins(nusc, "s19").shape == (8, 3)  # type: ignore[arg-type]


def test_real_occ3d_labels_file():
    labels = load_occ3d_labels(SAMPLE_LABELS)
    assert sorted(labels) == ["mask_camera", "mask_lidar", "semantics"]
    assert labels["semantics"].dtype == np.uint8
    assert labels["semantics"].shape == (200, 200, 16)
    assert labels["mask_camera"].dtype == bool
    assert labels["mask_lidar"].dtype == bool
    assert set(np.unique(labels["semantics"]).tolist()) == {0, 1, 3, 4, 6, 11, 13, 14, 15, 16, 17}
    assert 0 < labels["mask_camera"].mean() < 1


def test_labels_reader_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        load_occ3d_labels(tmp_path / "missing.npz")
    semantics = np.full((200, 200, 16), 17, dtype=np.uint8)
    mask = np.ones((200, 200, 16), dtype=np.uint8)
    np.savez(tmp_path / "no_mask.npz", semantics=semantics, mask_lidar=mask)
    with pytest.raises(ValueError, match="missing key 'mask_camera'"):
        load_occ3d_labels(tmp_path / "no_mask.npz")
    np.savez(
        tmp_path / "flat.npz", semantics=semantics.reshape(-1), mask_lidar=mask, mask_camera=mask
    )
    with pytest.raises(
        ValueError, match=r"'semantics' has shape \(640000,\), expected \(200, 200, 16\)"
    ):
        load_occ3d_labels(tmp_path / "flat.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"not a readable \.npz"):
        load_occ3d_labels(tmp_path / "junk.npz")


NUSCENES_MINI = Path(__file__).resolve().parents[1] / "data/nuscenes-mini-1sample"


@pytest.mark.skipif(not NUSCENES_MINI.is_dir(), reason="needs tests/data/nuscenes-mini-1sample")
def test_real_devkit_one_keyframe_scene():
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes(version="v1.0-mini", dataroot=str(NUSCENES_MINI), verbose=False)
    sample = nusc.sample[0]
    origins = rayiou_origins(nusc, sample["token"])
    lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    calibration = nusc.get("calibrated_sensor", lidar["calibrated_sensor_token"])
    # A one-keyframe scene has a single origin: its own lidar, in its ego frame.
    assert origins.shape == (1, 3)
    np.testing.assert_array_equal(origins[0].numpy(), np.array(calibration["translation"]))
