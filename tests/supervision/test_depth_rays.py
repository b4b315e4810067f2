"""The depth figures' rays: drawn from the input frame's lidar (else pseudo) points without
touching the supervision's draws, the global RNG or the training samples."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from queryocc_pl.supervision import PointCloud
from queryocc_pl.supervision.builder import build_supervision
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.depth_rays import draw_depth_rays
from queryocc_pl.supervision.frame import FrameObservation

WALL_X_M = 10.0
LIDAR_ORIGIN = (0.5, 0.0, 1.8)


def _make_frame(time_s: float = 0.0, h: int = 40, w: int = 80) -> FrameObservation:
    """One camera at the ego origin looking along +x at a wall x = 10 m (lower half; sky above,
    beyond ``max_depth_m``), and a lidar at ``LIDAR_ORIGIN`` with 300 returns on the wall."""
    intrinsics = torch.tensor([[40.0, 0.0, w / 2], [0.0, 40.0, h / 2], [0.0, 0.0, 1.0]])
    ego_SE3_cam = torch.eye(4)
    ego_SE3_cam[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    depth = np.full((h, w), WALL_X_M, np.float32)
    depth[: h // 2] = 300.0
    lidar_y = torch.linspace(-4.0, 4.0, 300)
    lidar = torch.stack([torch.full_like(lidar_y, WALL_X_M), lidar_y, torch.zeros(300)], dim=1)
    return FrameObservation(
        time_s=time_s,
        ego_SE3_cam=ego_SE3_cam[None],
        intrinsics=intrinsics[None],
        image_hw=[(h, w)],
        cam_time_s=torch.full((1,), time_s),
        depth_m=[depth],
        semantics=[None],
        vfm=[None],
        lidar_points=lidar,
        lidar_origin=torch.tensor(LIDAR_ORIGIN),
        lidar_time_s=time_s,
    )


def _build(config: SupervisionConfig, depth_rays: int, seed: int = 0):
    frames = [_make_frame(), _make_frame(time_s=0.5)]
    frames[1].depth_m = [np.full((40, 80), 20.0, np.float32)]  # the other frame: farther
    return build_supervision(
        frames,
        0,
        frames[0].ego_SE3_cam,
        frames[0].intrinsics,
        (32, 64),
        config,
        torch.Generator().manual_seed(seed),
        where="test",
        depth_rays=depth_rays,
    )


CONFIG = SupervisionConfig(offsets=(0, 1), points_per_frame=400, n_queries=2000, max_depth_m=60.0)


@pytest.mark.parametrize("source", ["pseudo", "lidar"])
def test_the_rays_end_on_the_input_frames_points(source: str) -> None:
    config = replace(CONFIG, source=source)
    rays = _build(config, 128).depth_rays
    assert rays is not None
    assert rays.shape == (128, 8)
    origin, direction, time_s, depth_m = rays[:, 0:3], rays[:, 3:6], rays[:, 6], rays[:, 7]
    ends = origin + depth_m[:, None] * direction
    # the input frame's wall at x = 10 m, never the other frame's 20 m nor the sky
    torch.testing.assert_close(ends[:, 0], torch.full((128,), WALL_X_M), atol=1e-4, rtol=0)
    torch.testing.assert_close(direction.norm(dim=1), torch.ones(128), atol=1e-6, rtol=0)
    assert (time_s == 0.0).all()
    expected_origin = torch.tensor(LIDAR_ORIGIN) if source == "lidar" else torch.zeros(3)
    torch.testing.assert_close(origin, expected_origin.expand(128, 3))
    assert len({tuple(row) for row in rays.tolist()}) == 128  # without replacement


def test_the_supervision_and_the_global_rng_are_untouched() -> None:
    state = torch.random.get_rng_state()
    with_rays, without = _build(CONFIG, 64), _build(CONFIG, 0)
    assert torch.equal(torch.random.get_rng_state(), state)
    assert without.depth_rays is None
    for key in ("queries", "occ", "sem", "depth"):
        assert torch.equal(getattr(with_rays, key), getattr(without, key)), key
    # the draw follows the sample's seed: the same seed the same rays, another seed others
    assert torch.equal(_build(CONFIG, 64).depth_rays, with_rays.depth_rays)
    assert not torch.equal(_build(CONFIG, 64, seed=1).depth_rays, with_rays.depth_rays)


def test_a_frame_with_fewer_points_pads_with_zero_rows() -> None:
    cloud = PointCloud(
        points_ego=torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]]),
        origins_ego=torch.zeros(3, 3),
        time_s=torch.tensor([0.1, 0.2, 0.3]),
        sem=torch.full((3,), -1),
    )
    rays = draw_depth_rays(cloud, 5, sample_seed=7)
    assert rays.shape == (5, 8)
    real = rays[rays[:, 7] > 0]
    # the point at its own origin has no ray; the other two, each once
    assert sorted(real[:, 7].tolist()) == pytest.approx([2.0, 5.0])
    assert (rays[2:] == 0).all()
    assert draw_depth_rays(PointCloud.empty(), 4, 0).eq(0).all()
