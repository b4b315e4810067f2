import math

import pytest
import torch

from queryocc_pl.geometry import se3_apply, se3_from_rotation_translation, se3_inverse
from queryocc_pl.supervision.point_cloud import PointCloud
from queryocc_pl.supervision.temporal import (
    TemporalWindow,
    assemble_window,
    move_to_t0,
    relative_ego_pose,
    time_offset_s,
)

T0_NS = 1_533_151_603_547_590_000  # a nuScenes-scale epoch timestamp


def _make_pose(x_m: float, y_m: float, yaw_rad: float) -> torch.Tensor:
    """global_SE3_ego in float64 at city-scale coordinates."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    rotation = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return se3_from_rotation_translation(
        rotation, torch.tensor([x_m, y_m, 0.0], dtype=torch.float64)
    )


def _make_cloud_from_global(
    points_global: torch.Tensor, global_SE3_ego: torch.Tensor
) -> PointCloud:
    ego_SE3_global = se3_inverse(global_SE3_ego)
    p = points_global.shape[0]
    origin_ego = torch.tensor([0.5, 0.0, 1.8])
    return PointCloud(
        points_ego=se3_apply(ego_SE3_global, points_global).float(),
        origins_ego=origin_ego.expand(p, 3).contiguous(),
        time_s=torch.zeros(p),
        sem=torch.zeros(p, dtype=torch.int64),
    )


def test_window_offsets() -> None:
    assert TemporalWindow().offsets == (-3, -2, -1, 0, 1, 2, 3)
    assert TemporalWindow.symmetric(3, 1).offsets == (-3, -2, -1, 0, 1, 2, 3)
    assert TemporalWindow.symmetric(2, 2).offsets == (-4, -2, 0, 2, 4)
    assert TemporalWindow.symmetric(0).offsets == (0,)
    assert TemporalWindow().frame_indices(1, 10) == [0, 1, 2, 3, 4]
    assert TemporalWindow().frame_indices(8, 10) == [5, 6, 7, 8, 9]
    with pytest.raises(ValueError, match="unique increasing"):
        TemporalWindow((0, 0, 1))
    with pytest.raises(ValueError, match="t0_index 10 outside"):
        TemporalWindow().frame_indices(10, 10)


def test_static_points_coincide_in_ego_t0() -> None:
    # The same world points observed from two poses 4 km from the city origin.
    g = torch.Generator().manual_seed(0)
    world = torch.rand(50, 3, generator=g, dtype=torch.float64) * 40 + torch.tensor(
        [4000.0, 2500.0, 0.0], dtype=torch.float64
    )
    pose_t0 = _make_pose(4010.0, 2510.0, 0.3)
    pose_t = _make_pose(4016.0, 2513.0, 0.45)
    cloud_t = _make_cloud_from_global(world, pose_t)
    moved = move_to_t0(cloud_t, pose_t, pose_t0, time_shift_s=0.5)
    expected = se3_apply(se3_inverse(pose_t0), world).float()
    assert torch.allclose(moved.points_ego, expected, atol=1e-4)
    # The origin is the sensor of frame t, seen from ego t0.
    sensor_global = se3_apply(pose_t, torch.tensor([[0.5, 0.0, 1.8]], dtype=torch.float64))
    assert torch.allclose(
        moved.origins_ego[0], se3_apply(se3_inverse(pose_t0), sensor_global)[0].float(), atol=1e-4
    )
    assert moved.time_s.unique().tolist() == [0.5]


def test_round_trip_t_to_t0_and_back() -> None:
    pose_t0 = _make_pose(-1200.0, 800.0, -1.0)
    pose_t = _make_pose(-1190.0, 805.0, -0.8)
    g = torch.Generator().manual_seed(1)
    cloud = PointCloud(
        points_ego=torch.randn(20, 3, generator=g) * 30,
        origins_ego=torch.randn(20, 3, generator=g),
        time_s=torch.full((20,), 0.01),
        sem=torch.arange(20) % 15,
    )
    there = move_to_t0(cloud, pose_t, pose_t0, time_shift_s=-1.5)
    back = move_to_t0(there, pose_t0, pose_t, time_shift_s=1.5)
    assert torch.allclose(back.points_ego, cloud.points_ego, atol=1e-4)
    assert torch.allclose(back.origins_ego, cloud.origins_ego, atol=1e-5)
    assert torch.allclose(back.time_s, cloud.time_s, atol=1e-6)
    relative = relative_ego_pose(pose_t0, pose_t)
    assert relative.dtype == torch.float64
    assert torch.allclose(
        relative @ relative_ego_pose(pose_t, pose_t0), torch.eye(4, dtype=torch.float64), atol=1e-12
    )
    assert torch.allclose(
        relative_ego_pose(pose_t0, pose_t0), torch.eye(4, dtype=torch.float64), atol=1e-12
    )


def test_time_offsets_are_exact_at_epoch_scale() -> None:
    assert time_offset_s(T0_NS + 499_999_999, T0_NS) == pytest.approx(0.499999999, abs=1e-12)
    assert time_offset_s(T0_NS - 1_500_000_000, T0_NS) == -1.5


def test_assemble_window_concatenates_frames_with_times() -> None:
    poses = torch.stack([_make_pose(100.0 + 5 * i, 0.0, 0.0) for i in range(3)])
    stamps = [T0_NS - 500_000_000, T0_NS, T0_NS + 500_000_000]
    world = torch.tensor([[130.0, 2.0, 0.0]], dtype=torch.float64)
    clouds = [_make_cloud_from_global(world, poses[i]) for i in range(3)]
    window = assemble_window(clouds, poses, stamps, t0_position=1)
    assert len(window) == 3
    assert window.time_s.tolist() == [-0.5, 0.0, 0.5]
    # One static world point, three observations, one position in ego t0.
    assert torch.allclose(window.points_ego, torch.tensor([25.0, 2.0, 0.0]).expand(3, 3), atol=1e-5)
    # The origins are the sensors of the three frames: 5 m apart along x.
    assert window.origins_ego[:, 0].tolist() == pytest.approx([-4.5, 0.5, 5.5], abs=1e-5)
    with pytest.raises(ValueError, match="3 clouds but"):
        assemble_window(clouds, poses[:2], stamps, 1)
