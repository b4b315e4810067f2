import math

import numpy as np
import pytest
import torch

from queryocc_pl.geometry import project, se3_apply, se3_from_rotation_translation, se3_inverse
from queryocc_pl.supervision.point_cloud import PointCloud
from queryocc_pl.supervision.pseudo_source import lift_depth_map

H, W = 24, 32
FX = 20.0


def _make_intrinsics(fx: float = FX, h: int = H, w: int = W) -> torch.Tensor:
    return torch.tensor([[fx, 0.0, w / 2], [0.0, fx, h / 2], [0.0, 0.0, 1.0]])


def _make_camera(position: tuple[float, float, float], pitch_down_deg: float = 0.0) -> torch.Tensor:
    """ego_SE3_cam of a forward-looking camera (cam z = ego x), pitched down about ego y."""
    ego_R_cam_front = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    a = math.radians(pitch_down_deg)
    # Rotation about ego +y by +a turns +x towards -z (down).
    pitch = torch.tensor(
        [[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]]
    )
    return se3_from_rotation_translation(
        pitch @ ego_R_cam_front, torch.tensor(position, dtype=torch.float32)
    )


def _make_ground_depth(ego_SE3_cam: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Analytic z-depth of the plane z_ego = 0 at every pixel centre (0 above the horizon)."""
    v, u = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(W) + 0.5, indexing="ij")
    rays_cam = torch.stack(
        [(u - W / 2) / FX, (v - H / 2) / FX, torch.ones_like(u)], dim=-1
    ).double()
    rays_ego = rays_cam @ ego_SE3_cam[:3, :3].double().T
    height = ego_SE3_cam[2, 3].double()
    depth = torch.where(
        rays_ego[..., 2] < -1e-6, height / -rays_ego[..., 2], torch.zeros_like(u).double()
    )
    return depth.float()


def test_fronto_parallel_wall_lifts_onto_the_wall() -> None:
    ego_SE3_cam = _make_camera((1.0, 0.5, 1.5))
    depth = torch.full((H, W), 10.0)
    cloud = lift_depth_map(depth, _make_intrinsics(), ego_SE3_cam, time_s=0.25)
    assert len(cloud) == H * W
    assert torch.allclose(cloud.points_ego[:, 0], torch.full((H * W,), 11.0), atol=1e-4)
    # Pixel (row 0, col 0) has its centre at (0.5, 0.5): lateral offset (0.5 - 16) / 20 * 10.
    first = cloud.points_ego[0]
    assert first[1].item() == pytest.approx(0.5 - (0.5 - W / 2) / FX * 10.0, abs=1e-4)
    assert first[2].item() == pytest.approx(1.5 - (0.5 - H / 2) / FX * 10.0, abs=1e-4)
    assert torch.allclose(cloud.origins_ego, torch.tensor([1.0, 0.5, 1.5]).expand(H * W, 3))
    assert cloud.time_s.unique().tolist() == [0.25]
    assert cloud.sem.unique().tolist() == [-1]
    assert cloud.vfm is None


def test_ground_plane_seen_by_tilted_camera() -> None:
    ego_SE3_cam = _make_camera((0.0, 0.0, 1.6), pitch_down_deg=12.0)
    intrinsics = _make_intrinsics()
    depth = _make_ground_depth(ego_SE3_cam, intrinsics)
    n_valid = int(((depth > 0) & (depth <= 60.0)).sum())
    assert 0 < n_valid < H * W  # the horizon crosses the image
    cloud = lift_depth_map(depth, intrinsics, ego_SE3_cam, max_depth_m=60.0)
    assert len(cloud) == n_valid
    assert cloud.points_ego[:, 2].abs().max().item() < 1e-4
    # Round trip: the points project back to pixel centres with their depth.
    uv, z = project(se3_apply(se3_inverse(ego_SE3_cam), cloud.points_ego), intrinsics)
    assert torch.allclose(uv - uv.floor(), torch.full_like(uv, 0.5), atol=1e-3)
    assert torch.allclose(z, depth[uv[:, 1].long(), uv[:, 0].long()], rtol=1e-5)


def test_semantics_at_lower_resolution_and_unknown() -> None:
    semantics = np.full((H // 2, W // 2), 255, dtype=np.uint8)
    semantics[:, : W // 4] = 3  # left half of the image: class 3
    semantics[0, W // 4] = 14
    cloud = lift_depth_map(
        torch.full((H, W), 5.0), _make_intrinsics(), _make_camera((0, 0, 1)), semantics=semantics
    )
    sem = cloud.sem.view(H, W)
    assert (sem[:, : W // 2] == 3).all()
    assert sem[0:2, W // 2 : W // 2 + 2].unique().tolist() == [14]  # one low-res pixel = 2 x 2
    assert (sem[2:, W // 2 :] == -1).all()


def test_bad_semantic_id_is_rejected() -> None:
    semantics = np.zeros((H, W), dtype=np.uint8)
    semantics[3, 3] = 20
    with pytest.raises(ValueError, match="semantics: holds id 20"):
        lift_depth_map(
            torch.ones(H, W), _make_intrinsics(), _make_camera((0, 0, 1)), semantics=semantics
        )


def test_vfm_bilinear_from_a_lower_resolution_map() -> None:
    # Feature = the full-resolution u and v of each low-res pixel centre: bilinear sampling
    # must reproduce the pixel's own (u, v) away from the border.
    hv, wv = H // 4, W // 4
    vv, uu = torch.meshgrid(
        (torch.arange(hv) + 0.5) * 4, (torch.arange(wv) + 0.5) * 4, indexing="ij"
    )
    vfm = torch.stack([uu, vv], dim=-1).half()  # the cache stores float16
    depth = torch.full((H, W), 3.0)
    cloud = lift_depth_map(depth, _make_intrinsics(), _make_camera((0, 0, 1)), vfm=vfm)
    assert cloud.vfm is not None
    assert cloud.vfm.dtype == torch.float32
    feats = cloud.vfm.view(H, W, 2)
    v, u = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(W) + 0.5, indexing="ij")
    interior = (u >= 2) & (u <= W - 2) & (v >= 2) & (v <= H - 2)
    assert torch.allclose(feats[..., 0][interior], u[interior], atol=1e-3)
    assert torch.allclose(feats[..., 1][interior], v[interior], atol=1e-3)
    nearest = lift_depth_map(
        depth, _make_intrinsics(), _make_camera((0, 0, 1)), vfm=vfm, vfm_mode="nearest"
    )
    assert nearest.vfm is not None
    assert nearest.vfm[0].tolist() == [2.0, 2.0]  # pixel (0, 0) lies in low-res pixel (0, 0)


def test_stride_max_points_and_invalid_depth() -> None:
    depth = torch.full((H, W), 8.0)
    depth[0, :] = 0.0  # no depth
    depth[1, :] = float("nan")
    intrinsics, camera = _make_intrinsics(), _make_camera((0, 0, 1))
    strided = lift_depth_map(depth, intrinsics, camera, pixel_stride=2)
    assert len(strided) == (H // 2 - 1) * (W // 2)  # rows 0 and 1 gone; row 0 on the grid
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    a = lift_depth_map(depth, intrinsics, camera, max_points=50, generator=g1)
    b = lift_depth_map(depth, intrinsics, camera, max_points=50, generator=g2)
    assert len(a) == 50
    assert torch.equal(a.points_ego, b.points_ego)
    with pytest.raises(ValueError, match="pixel_stride must be >= 1"):
        lift_depth_map(depth, intrinsics, camera, pixel_stride=0)


@pytest.mark.usefixtures("hand_checks")
def test_intrinsics_that_are_not_3x3_are_an_error() -> None:
    depth = torch.full((H, W), 5.0)
    with pytest.raises(ValueError, match=r"intrinsics: expected a \(3, 3\) tensor"):
        lift_depth_map(depth, torch.eye(4), _make_camera((0, 0, 1)))


def test_two_cameras_concatenate_with_partial_vfm() -> None:
    """How the builder joins a frame's cameras: one camera with VFM features, one without."""
    cameras = [_make_camera((0, 0, 1)), _make_camera((2, 0, 1))]
    vfm = [torch.ones(H // 2, W // 2, 3), None]
    clouds = [
        lift_depth_map(torch.full((H, W), depth), _make_intrinsics(), camera, time_s, vfm=v)
        for depth, camera, time_s, v in zip((4.0, 6.0), cameras, (0.0, 0.1), vfm, strict=True)
    ]
    cloud = PointCloud.concat(clouds)
    assert len(cloud) == 2 * H * W
    assert cloud.vfm_mask is not None
    assert cloud.vfm_mask[: H * W].all()
    assert not cloud.vfm_mask[H * W :].any()
    assert cloud.time_s[H * W :].unique().tolist() == pytest.approx([0.1])
    assert torch.allclose(cloud.points_ego[H * W :, 0], torch.full((H * W,), 8.0))
