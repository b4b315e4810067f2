import math

import pytest
import torch

from queryocc_pl.classes import TRAIN_CLASS_NAMES
from queryocc_pl.geometry import project, se3_from_rotation_translation
from queryocc_pl.supervision.lidar_source import label_lidar_points, min_depth_visibility

H, W = 40, 60
FX = 30.0
CAR = TRAIN_CLASS_NAMES.index("car")
TRUCK = TRAIN_CLASS_NAMES.index("truck")


def _make_camera(
    yaw_deg: float = 0.0, position: tuple[float, float, float] = (0.0, 0.0, 1.5)
) -> torch.Tensor:
    ego_R_cam_front = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    a = math.radians(yaw_deg)
    yaw = torch.tensor(
        [[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]]
    )
    return se3_from_rotation_translation(yaw @ ego_R_cam_front, torch.tensor(position))


def _make_rig(yaws_deg: tuple[float, ...] = (0.0,)) -> tuple[torch.Tensor, torch.Tensor]:
    intrinsics = torch.tensor([[FX, 0.0, W / 2], [0.0, FX, H / 2], [0.0, 0.0, 1.0]])
    cameras = torch.stack([_make_camera(y) for y in yaws_deg])
    return intrinsics.expand(len(yaws_deg), 3, 3).clone(), cameras


def _make_semantics(value: int) -> torch.Tensor:
    return torch.full((H, W), value, dtype=torch.uint8)


def test_hidden_point_takes_no_label_but_the_nearer_one_does() -> None:
    intrinsics, cameras = _make_rig()
    points = torch.tensor(
        [
            [10.0, 0.0, 1.5],  # nearer, on the optical axis
            [20.0, 0.0, 1.5],  # hidden behind it, same pixel
            [10.0, 3.0, 1.5],  # visible elsewhere
            [-10.0, 0.0, 1.5],  # behind the camera
        ]
    )
    cloud = label_lidar_points(
        points,
        intrinsics,
        cameras,
        (H, W),
        origin_ego=torch.tensor([0.0, 0.0, 2.0]),
        semantics=[_make_semantics(CAR)],
        vfm=[torch.ones(H // 2, W // 2, 4)],
    )
    assert cloud.sem.tolist() == [CAR, -1, CAR, -1]
    assert cloud.vfm_mask is not None
    assert cloud.vfm_mask.tolist() == [True, False, True, False]
    assert cloud.vfm is not None
    assert cloud.vfm[1].abs().sum().item() == 0.0
    assert cloud.vfm[0].tolist() == [1.0, 1.0, 1.0, 1.0]
    # Every point is kept for occupancy, with the lidar origin.
    assert torch.equal(cloud.points_ego, points)
    assert torch.equal(cloud.origins_ego, torch.tensor([0.0, 0.0, 2.0]).expand(4, 3))


def test_margin_and_neighbourhood_of_the_min_depth_filter() -> None:
    intrinsics, cameras = _make_rig()
    # 1 px to the side at 20 m: 20 / FX m; the neighbourhood catches it, the pixel alone not.
    behind_next_pixel = torch.tensor([[10.0, 0.0, 1.5], [20.0, -20.0 / FX, 1.5]])
    kwargs = {"origin_ego": torch.zeros(3), "semantics": [_make_semantics(TRUCK)]}
    wide = label_lidar_points(
        behind_next_pixel, intrinsics, cameras, (H, W), neighbourhood_px=2, **kwargs
    )
    assert wide.sem.tolist() == [TRUCK, -1]
    narrow = label_lidar_points(
        behind_next_pixel, intrinsics, cameras, (H, W), neighbourhood_px=0, **kwargs
    )
    assert narrow.sem.tolist() == [TRUCK, TRUCK]
    within_margin = torch.tensor([[10.0, 0.0, 1.5], [10.8, 0.0, 1.5]])
    kept = label_lidar_points(
        within_margin, intrinsics, cameras, (H, W), min_depth_margin_m=1.0, **kwargs
    )
    assert kept.sem.tolist() == [TRUCK, TRUCK]
    strict = label_lidar_points(
        within_margin, intrinsics, cameras, (H, W), min_depth_margin_m=0.5, **kwargs
    )
    assert strict.sem.tolist() == [TRUCK, -1]


def test_min_depth_visibility_matches_a_plain_loop() -> None:
    g = torch.Generator().manual_seed(0)
    p, h, w, k, margin = 300, 12, 16, 1, 0.7
    uv = torch.rand(p, 2, generator=g) * torch.tensor([w + 4.0, h + 4.0]) - 2.0
    depth = torch.rand(p, generator=g) * 10 + 0.05
    valid = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    fast = min_depth_visibility(uv, depth, valid, (h, w), margin, k)
    cols, rows = uv[:, 0].floor().long(), uv[:, 1].floor().long()
    for i in range(p):
        if not valid[i]:
            assert not fast[i]
            continue
        near = valid & ((cols - cols[i]).abs() <= k) & ((rows - rows[i]).abs() <= k)
        expected = depth[i] <= depth[near].min() + margin
        assert bool(fast[i]) == bool(expected), i


def test_overlapping_cameras_label_from_the_more_central_view() -> None:
    intrinsics, cameras = _make_rig((0.0, 40.0))  # the second camera looks 40 deg to the left
    points = torch.tensor([[10.0, 0.5, 1.5], [10.0, 7.0, 1.5]])  # near cam 0's / cam 1's centre
    # The second point is seen by both cameras.
    uv, z = project((points - cameras[0, :3, 3]) @ cameras[0, :3, :3], intrinsics[0])
    assert (z > 0).all()
    assert (uv[:, 0] >= 0).all()
    assert (uv[:, 0] < W).all()
    cloud = label_lidar_points(
        points,
        intrinsics,
        cameras,
        [(H, W), (H, W)],
        origin_ego=torch.zeros(3),
        semantics=[_make_semantics(CAR), _make_semantics(TRUCK)],
    )
    assert cloud.sem.tolist() == [CAR, TRUCK]


def test_points_in_the_lidar_frame_and_per_point_times() -> None:
    intrinsics, cameras = _make_rig()
    ego_SE3_lidar = se3_from_rotation_translation(torch.eye(3), torch.tensor([1.0, 0.0, 1.8]))
    points_lidar = torch.tensor([[9.0, 0.0, -0.3], [5.0, 1.0, -0.3]])
    cloud = label_lidar_points(
        points_lidar,
        intrinsics,
        cameras,
        (H, W),
        ego_SE3_lidar=ego_SE3_lidar,
        time_s=torch.tensor([-0.05, 0.01]),
    )
    assert torch.allclose(cloud.points_ego, torch.tensor([[10.0, 0.0, 1.5], [6.0, 1.0, 1.5]]))
    assert torch.equal(cloud.origins_ego, torch.tensor([1.0, 0.0, 1.8]).expand(2, 3))
    assert cloud.time_s.tolist() == pytest.approx([-0.05, 0.01])
    assert cloud.sem.tolist() == [-1, -1]  # no semantic maps: unknown
    assert cloud.vfm is None


def test_missing_origin_and_bad_shapes_raise() -> None:
    intrinsics, cameras = _make_rig()
    with pytest.raises(ValueError, match="give origin_ego or ego_SE3_lidar"):
        label_lidar_points(torch.zeros(2, 3), intrinsics, cameras, (H, W))
    with pytest.raises(ValueError, match="semantics has 2 entries for 1 cameras"):
        label_lidar_points(
            torch.zeros(2, 3),
            intrinsics,
            cameras,
            (H, W),
            origin_ego=torch.zeros(3),
            semantics=[None, None],
        )
