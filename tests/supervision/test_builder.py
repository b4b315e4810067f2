"""build_supervision: the dataset-agnostic assembly of a sample's queries, incl. free-space rays."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from queryocc_pl.errors import ConfigError
from queryocc_pl.supervision import PointCloud, free_space_queries
from queryocc_pl.supervision.builder import build_supervision
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.frame import FrameObservation

WALL_X_M = 10.0


def _make_frame(sky_depth_m: float = 300.0, h: int = 40, w: int = 80) -> FrameObservation:
    """One camera at the ego origin looking along +x at a wall x = 10 m in the lower half, sky above."""
    intrinsics = torch.tensor([[40.0, 0.0, w / 2], [0.0, 40.0, h / 2], [0.0, 0.0, 1.0]])
    ego_SE3_cam = torch.eye(4)
    ego_SE3_cam[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    depth = np.full((h, w), WALL_X_M, np.float32)
    depth[: h // 2] = sky_depth_m
    sem = np.full((h, w), 13, np.uint8)
    sem[: h // 2] = 255
    return FrameObservation(
        time_s=0.0,
        ego_SE3_cam=ego_SE3_cam[None],
        intrinsics=intrinsics[None],
        image_hw=[(h, w)],
        cam_time_s=torch.zeros(1),
        depth_m=[depth],
        semantics=[sem],
        vfm=[None],
    )


def _build(config: SupervisionConfig, frame: FrameObservation):
    return build_supervision(
        [frame],
        0,
        frame.ego_SE3_cam,
        frame.intrinsics,
        (32, 64),
        config,
        torch.Generator().manual_seed(0),
        where="test",
    )


def test_sky_rays_give_their_pixel_share_of_negatives_and_no_positive() -> None:
    config = SupervisionConfig(
        offsets=(0,), points_per_frame=5000, n_queries=20_000, max_depth_m=60.0
    )
    targets = _build(config, _make_frame())
    n_neg = 10_000
    occ, q = targets.occ, targets.queries
    assert int(occ.sum()) == 10_000
    # every positive is on the wall, within delta behind it
    pos = q[occ == 1]
    assert pos[:, 0].min() >= WALL_X_M - 1e-4
    assert pos[:, 0].max() <= WALL_X_M + config.delta_m * 1.2
    # half the pixels are sky: about half the negatives are free-space rays beyond the wall
    neg = q[occ == 0]
    beyond_wall = (neg[:, 0] > WALL_X_M).sum().item()
    assert beyond_wall > 0.3 * n_neg
    assert neg[:, :3].norm(dim=1).max() <= config.max_depth_m + 1e-3
    # sky negatives point upwards (upper image half = +z in ego)
    assert (neg[neg[:, 0] > WALL_X_M][:, 2] > 0).all()
    assert (targets.sem[occ == 0] == -1).all()
    short = _build(
        SupervisionConfig(offsets=(0,), n_queries=20_000, max_depth_m=60.0, free_ray_length_m=25.0),
        _make_frame(),
    )
    neg = short.queries[short.occ == 0]
    assert neg[:, :3].norm(dim=1).max() <= 25.0 + 1e-3


def test_free_space_rays_off_and_sky_without_depth_give_wall_rays_only() -> None:
    for config, frame in (
        (
            SupervisionConfig(
                offsets=(0,), n_queries=4000, free_space_rays=False, max_depth_m=60.0
            ),
            _make_frame(),
        ),
        (
            SupervisionConfig(offsets=(0,), n_queries=4000, max_depth_m=60.0),
            _make_frame(sky_depth_m=0.0),
        ),
    ):
        targets = _build(config, frame)
        neg = targets.queries[targets.occ == 0]
        assert (neg[:, 0] < WALL_X_M).all()


def test_free_space_queries_lie_on_their_rays() -> None:
    origins = torch.zeros(3, 3)
    ends = torch.tensor([[10.0, 0.0, 0.0], [0.0, 20.0, 0.0], [0.0, 0.0, 5.0]])
    rays = PointCloud(
        points_ego=ends,
        origins_ego=origins,
        time_s=torch.tensor([0.0, 0.5, 1.0]),
        sem=torch.full((3,), -1),
    )
    q = free_space_queries(rays, 3000, torch.Generator().manual_seed(1))
    nonzero = (q[:, :3] != 0).sum(dim=1)
    assert (nonzero == 1).all()  # each query on one axis-aligned ray
    r = q[:, :3].abs().sum(dim=1) / ends.abs().sum(dim=1)[q[:, :3].abs().argmax(dim=1)]
    assert (r > 0).all()
    assert (r < 1).all()
    on_y = q[:, 1] != 0
    assert torch.equal(q[on_y, 3], torch.full((int(on_y.sum()),), 0.5))
    with pytest.raises(ValueError, match="no free-space ray"):
        free_space_queries(PointCloud.empty(), 4)


@pytest.mark.parametrize("stride", [16, 8])
def test_depth_targets_follow_depth_stride(stride: int) -> None:
    targets = _build(SupervisionConfig(n_queries=100, depth_stride=stride), _make_frame())
    assert targets.depth.shape == (1, 32 // stride, 64 // stride)
    # the lower half sees the wall at 10 m (z-depth); the sky half keeps its far pseudo depth,
    # so the depth head learns the infinity bin there
    rows = 32 // stride
    lower, upper = targets.depth[0, rows // 2 :], targets.depth[0, : rows // 2]
    assert torch.allclose(lower, torch.full_like(lower, WALL_X_M), atol=1e-3)
    assert torch.allclose(upper, torch.full_like(upper, 300.0), rtol=1e-3)


def test_lidar_source_has_no_sky_depth_target() -> None:
    frame = replace(
        _make_frame(),
        lidar_points=torch.tensor([[WALL_X_M, 0.0, -1.0]]),
        lidar_origin=torch.zeros(3),
        lidar_time_s=0.0,
    )
    targets = _build(SupervisionConfig(source="lidar", n_queries=100), frame)
    assert int((targets.depth > 0).sum()) == 1  # the one lidar return, no sky target


def test_depth_stride_must_be_an_encoder_stride() -> None:
    with pytest.raises(ValueError, match="depth_stride must be 8 or 16"):
        SupervisionConfig(depth_stride=32)


@pytest.mark.usefixtures("hand_checks")
def test_unknown_negative_sampling_is_refused_at_construction() -> None:
    with pytest.raises(ConfigError, match=r"supervision\.negative_sampling must be 'ray' or"):
        SupervisionConfig(negative_sampling="sphere")  # type: ignore[arg-type]


def test_far_pixels_train_the_infinity_bin_only_with_far_depth_targets() -> None:
    """The sky (300 m, beyond max_depth_m = 60 m) is a depth target at 300 m with the default
    (configs/queryocc_extended.yaml) and no target in the paper's recipe (configs/queryocc.yaml);
    the wall below is a target either way."""
    on = SupervisionConfig(offsets=(0,), n_queries=2000, max_depth_m=60.0)
    off = replace(on, far_depth_targets=False, free_space_rays=False)
    depth_on, depth_off = _build(on, _make_frame()).depth[0], _build(off, _make_frame()).depth[0]
    top, bottom = 0, 1  # the 2 x 4 cells of the 32 x 64 input at stride 16: sky, then wall
    assert torch.allclose(depth_on[top], torch.full_like(depth_on[top], 300.0))
    assert (depth_off[top] == 0).all()
    assert depth_on.shape == (2, 4)
    assert torch.equal(depth_on[bottom], depth_off[bottom])
    assert torch.allclose(depth_on[bottom], torch.full((4,), WALL_X_M))
    # and without free-space rays no negative lies beyond the wall
    targets = _build(off, _make_frame())
    assert (targets.queries[targets.occ == 0][:, 0] <= WALL_X_M + 1e-4).all()


def test_max_range_keeps_queries_and_near_free_space_inside_the_square() -> None:
    config = SupervisionConfig(offsets=(0,), n_queries=20_000, max_depth_m=60.0, max_range_m=30.0)
    targets = _build(config, _make_frame())
    q, occ = targets.queries, targets.occ
    assert q.shape == (20_000, 4)
    assert int(occ.sum()) == 10_000
    assert bool((q[:, :2].abs() <= 30.0 + 1e-4).all())
    # the sky's free-space rays (60 m long) still give negatives, up to the range
    sky = q[(occ == 0) & (q[:, 0] > WALL_X_M)]
    assert len(sky) > 0.3 * 10_000
    assert sky[:, :2].abs().max().item() > 25.0
    unlimited = _build(replace(config, max_range_m=None), _make_frame())
    assert unlimited.queries[:, :2].abs().max().item() > 40.0
