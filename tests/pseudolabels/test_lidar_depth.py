from __future__ import annotations

import numpy as np
import pytest
import torch

from queryocc_pl.cli.prep import main
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels.images import scaled_intrinsics
from queryocc_pl.pseudolabels.lidar_depth import (
    LidarDepthProvider,
    collect_sweeps,
    nearest_per_pixel,
    pose_matrix,
    project_to_pixels,
    read_lidar_file,
    sparse_depth_map,
    transform_points,
)
from queryocc_pl.supervision import lift_depth_map

from .conftest import LIDAR_TOKEN, SAMPLE_ROOT, VERSION


def _make_intrinsics(f: float = 10.0, cx: float = 4.0, cy: float = 3.0) -> np.ndarray:
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def _reference_depth(
    points_cam: np.ndarray, intrinsics: np.ndarray, hw: tuple[int, int]
) -> np.ndarray:
    """Plain loop: every point in front, nearest per floor(u, v) pixel."""
    depth = np.zeros(hw, dtype=np.float32)
    for x, y, z in points_cam:
        if z <= 0.1:
            continue
        u = intrinsics[0, 0] * x / z + intrinsics[0, 2]
        v = intrinsics[1, 1] * y / z + intrinsics[1, 2]
        col, row = int(np.floor(u)), int(np.floor(v))
        if 0 <= col < hw[1] and 0 <= row < hw[0] and (depth[row, col] == 0 or z < depth[row, col]):
            depth[row, col] = z
    return depth


def test_nearest_point_per_pixel_matches_a_plain_loop() -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform([-3, -3, -1], [3, 3, 8], size=(400, 3))
    K = _make_intrinsics()
    fast = sparse_depth_map(points, K, (6, 8))
    np.testing.assert_array_equal(fast, _reference_depth(points, K, (6, 8)))
    assert (fast > 0).sum() > 20


def test_two_points_in_one_pixel_keep_the_nearer_and_ties_keep_the_first() -> None:
    K = _make_intrinsics()
    # (0, 0, z) projects to u=4, v=3 -> pixel (row 3, col 4) for every z.
    points = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 2.0], [0.0, 0.0, 7.0], [0.0, 0.0, -2.0]])
    depth = sparse_depth_map(points, K, (6, 8))
    assert depth[3, 4] == pytest.approx(2.0)
    assert (depth > 0).sum() == 1
    rows, cols, z, index = project_to_pixels(np.array([[0, 0, 3.0], [0, 0, 3.0]]), K, (6, 8))
    assert index[nearest_per_pixel(rows, cols, z, 8)].tolist() == [0]


class _FakeNusc:
    """The three devkit tables ``collect_sweeps`` reads, for a chain of 5 sweeps."""

    def __init__(self) -> None:
        self.tables: dict[str, dict[str, dict]] = {
            "sample_data": {},
            "ego_pose": {},
            "calibrated_sensor": {},
        }
        tokens = [f"sd{i}" for i in range(5)]
        for i, token in enumerate(tokens):
            self.tables["sample_data"][token] = {
                "filename": f"sweeps/LIDAR_TOP/{i}.pcd.bin",
                "timestamp": 1000 * i,
                "prev": tokens[i - 1] if i > 0 else "",
                "next": tokens[i + 1] if i < 4 else "",
                "ego_pose_token": f"pose{i}",
                "calibrated_sensor_token": "calib",
            }
            self.tables["ego_pose"][f"pose{i}"] = {
                "translation": [2.0 * i, 0, 0],
                "rotation": [1, 0, 0, 0],
            }
        self.tables["calibrated_sensor"]["calib"] = {
            "translation": [0, 0, 1.8],
            "rotation": [1, 0, 0, 0],
        }

    def get(self, table: str, token: str) -> dict:
        return self.tables[table][token]


def test_sweeps_follow_the_chain_and_stop_at_its_ends() -> None:
    nusc = _FakeNusc()
    sweeps = collect_sweeps(nusc, "sd1", 2)
    assert [s.timestamp_us for s in sweeps] == [1000, 0, 2000, 3000]
    assert sweeps[0].global_SE3_lidar[:3, 3].tolist() == [2.0, 0.0, 1.8]
    assert len(collect_sweeps(nusc, "sd2", 0)) == 1
    with pytest.raises(ValueError, match="num_sweeps"):
        collect_sweeps(nusc, "sd2", -1)


def test_ego_motion_compensation_maps_a_static_point_to_the_same_pixel() -> None:
    # A static world point seen by two sweeps whose ego moved 2 m: both sweeps' points land on
    # the same camera pixel once each uses its own pose (the provider's composition).
    nusc = _FakeNusc()
    world = np.array([[30.0, 1.0, 1.0]])
    cam_SE3_global = np.linalg.inv(pose_matrix([1.0, 0, 1.5], [0.5, -0.5, 0.5, -0.5]))  # x fwd -> z
    for sweep in collect_sweeps(nusc, "sd2", 1):
        points_lidar = transform_points(np.linalg.inv(sweep.global_SE3_lidar), world)
        back = transform_points(cam_SE3_global @ sweep.global_SE3_lidar, points_lidar)
        np.testing.assert_allclose(back, transform_points(cam_SE3_global, world), atol=1e-9)
    assert transform_points(cam_SE3_global, world)[0, 2] == pytest.approx(29.0)


def test_real_sample_depth_agrees_with_direct_projection(real_selection) -> None:
    record = real_selection.images[0]  # CAM_FRONT
    provider = LidarDepthProvider(real_selection.nusc, SAMPLE_ROOT)
    depth = provider(record)
    cam = record.camera
    assert depth.shape == (900, 1600)
    valid = depth > 0
    assert 0.001 < valid.mean() < 0.02  # ~3k of 1.44M pixels: sparse
    assert depth[valid].min() > 1.0
    assert depth[valid].max() < 120.0
    # Direct projection in one go: lidar -> ego(t_lidar) -> global -> ego(t_cam) -> camera.
    raw = read_lidar_file(SAMPLE_ROOT / record.keyframe.lidar_filename)[:, :3]
    raw = raw[np.linalg.norm(raw[:, :2], axis=1) > 1.0]
    key = record.keyframe
    cam_SE3_lidar = (
        np.linalg.inv(cam.world_SE3_ego @ cam.ego_SE3_cam) @ key.global_SE3_ego @ key.ego_SE3_lidar
    )
    direct = _reference_depth(transform_points(cam_SE3_lidar, raw), cam.intrinsics, (900, 1600))
    np.testing.assert_allclose(depth, direct, rtol=1e-6)


def test_scaled_depth_uses_scaled_intrinsics(real_selection) -> None:
    record = real_selection.images[0]
    provider = LidarDepthProvider(real_selection.nusc, SAMPLE_ROOT, scale=0.25)
    depth = provider(record)
    assert depth.shape == (225, 400)
    K = scaled_intrinsics(record.camera.intrinsics, (900, 1600), (225, 400))
    np.testing.assert_allclose(K[:2].ravel(), record.camera.intrinsics[:2].ravel() * 0.25)
    assert (depth > 0).sum() < (
        provider.__class__(real_selection.nusc, SAMPLE_ROOT)(record) > 0
    ).sum()


def test_prep_depth_lidar_cache_lifts_back_onto_the_lidar_points(tmp_path, capsys) -> None:
    out = tmp_path / "cache"
    argv = ["depth", "--provider", "lidar", "--dataroot", str(SAMPLE_ROOT), "--version", VERSION]
    assert main([*argv, "--split", "mini_train", "--out", str(out), "--no-progress"]) == 0
    assert '"processed": 6' in capsys.readouterr().out
    cache = PseudoLabelCache(out)
    assert cache.manifest()["products"]["depth"]["provider"] == "lidar"
    from queryocc_pl.pseudolabels.images import select_images

    record = select_images(SAMPLE_ROOT, VERSION).images[0]
    stored = np.load(cache.path("depth", record.rel))
    assert stored.dtype == np.float16
    assert stored.shape == (900, 1600)
    cam, key = record.camera, record.keyframe
    # Lift the cached map with the supervision code, in the ego frame at the image time.
    cloud = lift_depth_map(
        cache.read_depth(record.rel),
        torch.from_numpy(cam.intrinsics).float(),
        torch.from_numpy(cam.ego_SE3_cam).float(),
    )
    lifted = cloud.points_ego.double().numpy()
    raw = read_lidar_file(SAMPLE_ROOT / key.lidar_filename)[:, :3]
    ego_cam_SE3_lidar = np.linalg.inv(cam.world_SE3_ego) @ key.global_SE3_ego @ key.ego_SE3_lidar
    lidar_ego = transform_points(ego_cam_SE3_lidar, raw)
    # Nearest original point of every lifted point: half a pixel of ray offset plus float16.
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(lidar_ego).query(lifted)
    assert len(lifted) == int((stored > 0).sum()) > 1000
    assert np.percentile(distance, 99) < 0.1
    assert distance.max() < 0.2
    assert record.lidar_token == LIDAR_TOKEN
