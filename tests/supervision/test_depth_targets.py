import pytest
import torch

from queryocc_pl.geometry import project, se3_apply, se3_from_rotation_translation, se3_inverse
from queryocc_pl.supervision.depth_targets import depth_targets, feature_hw, pool_depth_map

H, W, STRIDE = 64, 96, 16
FX = 40.0


def _make_rig() -> tuple[torch.Tensor, torch.Tensor]:
    """A forward camera at (0.5, 0, 1.5) and a rear-looking one, 64 x 96 px."""
    ego_R_cam_front = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    rear = torch.tensor([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]) @ ego_R_cam_front
    cameras = se3_from_rotation_translation(
        torch.stack([ego_R_cam_front, rear]), torch.tensor([[0.5, 0.0, 1.5], [-0.5, 0.0, 1.5]])
    )
    intrinsics = torch.tensor([[FX, 0.0, W / 2], [0.0, FX, H / 2], [0.0, 0.0, 1.0]]).expand(2, 3, 3)
    return cameras, intrinsics


def _make_wall_points(x_m: float, spacing_m: float = 0.05) -> torch.Tensor:
    ys = torch.arange(-12.0, 12.0, spacing_m)
    zs = torch.arange(-6.0, 9.0, spacing_m)
    yy, zz = torch.meshgrid(ys, zs, indexing="ij")
    return torch.stack([torch.full_like(yy, x_m), yy, zz], dim=-1).reshape(-1, 3)


def test_fronto_parallel_wall_gives_its_distance_in_every_cell() -> None:
    cameras, intrinsics = _make_rig()
    wall = _make_wall_points(10.5)  # 10 m in front of the front camera
    behind = _make_wall_points(20.5, spacing_m=0.5)  # hidden: the nearest depth wins
    depth = depth_targets(torch.cat([behind, wall]), cameras, intrinsics, (H, W), STRIDE)
    assert depth.shape == (2, H // STRIDE, W // STRIDE)
    assert torch.allclose(depth[0], torch.full((4, 6), 10.0), atol=1e-4)
    assert depth[1].abs().sum().item() == 0.0  # the rear camera sees nothing of the wall


def test_matches_a_plain_loop_over_points() -> None:
    cameras, intrinsics = _make_rig()
    g = torch.Generator().manual_seed(0)
    points = torch.randn(500, 3, generator=g) * torch.tensor([15.0, 15.0, 3.0])
    fast = depth_targets(points, cameras, intrinsics, (H, W), STRIDE)
    reference = torch.zeros_like(fast)
    for cam in range(2):
        uv, z = project(se3_apply(se3_inverse(cameras[cam]), points), intrinsics[cam])
        for (u, v), d in zip(uv.tolist(), z.tolist(), strict=True):
            if d > 0.1 and 0 <= u < W and 0 <= v < H:
                cell = reference[cam, int(v // STRIDE), int(u // STRIDE)]
                if cell == 0 or d < cell:
                    reference[cam, int(v // STRIDE), int(u // STRIDE)] = d
    assert (reference > 0).sum().item() > 10
    assert torch.equal(fast, reference)


def test_pool_depth_map_min_and_median() -> None:
    depth = torch.zeros(1, 4, 6)
    depth[0, 0:2, 0:2] = torch.tensor([[5.0, 1.0], [3.0, 0.0]])  # one invalid pixel
    depth[0, 2:4, 4:6] = torch.tensor([[2.0, float("nan")], [8.0, 4.0]])
    assert pool_depth_map(depth, (2, 3), "min").tolist() == [[[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]]
    # Lower median: of (5, 1, 3) -> 3; of (2, 8, 4) -> 4.
    assert pool_depth_map(depth, (2, 3), "median").tolist() == [[[3.0, 0.0, 0.0], [0.0, 0.0, 4.0]]]
    with pytest.raises(ValueError, match="not a multiple"):
        pool_depth_map(depth, (3, 3))


@pytest.mark.usefixtures("hand_checks")
def test_pool_depth_map_unknown_reduction_is_an_error() -> None:
    with pytest.raises(ValueError, match="reduction must be"):
        pool_depth_map(torch.zeros(1, 4, 6), (2, 3), "mean")  # type: ignore[arg-type]


def test_pooling_a_dense_ground_plane_agrees_with_projection() -> None:
    # Dense z-depth of the plane z_ego = 0 under the front camera, pooled by min, equals
    # the nearest depth of the lifted pixel centres: the two target paths agree.
    cameras, intrinsics = _make_rig()
    v, u = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(W) + 0.5, indexing="ij")
    rays_cam = torch.stack([(u - W / 2) / FX, (v - H / 2) / FX, torch.ones_like(u)], dim=-1)
    rays_ego = rays_cam @ cameras[0, :3, :3].T
    dense = torch.where(rays_ego[..., 2] < -1e-6, 1.5 / -rays_ego[..., 2], torch.zeros_like(u))
    points = (rays_cam * dense.unsqueeze(-1))[dense > 0] @ cameras[0, :3, :3].T + cameras[0, :3, 3]
    projected = depth_targets(points, cameras[:1], intrinsics[:1], (H, W), STRIDE)
    pooled = pool_depth_map(dense.unsqueeze(0), feature_hw((H, W), STRIDE), "min")
    assert torch.allclose(projected, pooled, rtol=1e-4)
    assert (pooled[0, :2] == 0).all()
    assert (pooled[0, 2:] > 0).all()
    # Bottom row, 31.5 px below the principal point: z-depth = height * fx / 31.5.
    assert pooled[0, 3].min().item() == pytest.approx(1.5 * FX / 31.5, rel=1e-5)


def test_indivisible_image_size_raises() -> None:
    cameras, intrinsics = _make_rig()
    with pytest.raises(ValueError, match="not divisible by stride 16"):
        depth_targets(torch.zeros(1, 3), cameras, intrinsics, (900, 1600), 16)


@pytest.mark.parametrize(
    ("map_scale", "input_hw"), [(1.0, (48, 64)), (0.5, (32, 96)), (0.37, (64, 96))]
)
@pytest.mark.parametrize("max_range_m", [None, 35.0])
@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_map_depth_targets_equal_lifting_every_pixel_and_projecting(
    map_scale, input_hw, dtype, max_range_m
) -> None:
    """The input cameras' own depth maps, pooled per cell without lifting (the training path),
    against the plain definition: every pixel lifted, projected into the (resized, cropped)
    network input and min-reduced per cell."""
    from queryocc_pl.geometry import scale_crop_intrinsics
    from queryocc_pl.supervision import lift_depth_map
    from queryocc_pl.supervision.depth_targets import map_depth_targets

    cameras, _ = _make_rig()
    generator = torch.Generator().manual_seed(0)
    h_map, w_map = round(90 * map_scale), round(160 * map_scale)
    image_k = torch.tensor([[120.0, 0.0, 81.3], [0.0, 118.0, 44.2], [0.0, 0.0, 1.0]])
    map_k = scale_crop_intrinsics(image_k, w_map / 160, h_map / 90)
    # the network input: the image resized by 0.55 and cropped (top 9 rows, left 12 columns)
    input_k = scale_crop_intrinsics(image_k, 0.55, 0.55, crop_left_px=12.0, crop_top_px=9.0)
    maps = []
    for _ in range(2):
        depth = torch.rand(h_map, w_map, generator=generator) * 60 + 0.05
        depth[torch.rand(h_map, w_map, generator=generator) < 0.2] = 0.0
        depth[:3, :5] = float("nan")
        depth[3:5, :5] = float("inf")
        depth[5:7, :5] = -3.0
        depth[7:9, :9] = 0.0999  # at most the 0.1 m minimum: no target
        depth[h_map // 2 :] = 50.0 + 10 * depth[h_map // 2 :] / 60  # a far half (50-60 m)
        # a band around the 35 m range (rays 33-43 m): cells the range boundary crosses
        depth[h_map // 4 : h_map // 2] = 33.0 + 3 * depth[h_map // 4 : h_map // 2] / 60
        maps.append(depth.numpy().astype(dtype))
    ours = map_depth_targets(
        maps, map_k.expand(2, 3, 3), input_k.expand(2, 3, 3), input_hw, 8, max_range_m=max_range_m
    )
    reference = torch.zeros_like(ours)
    for c in range(2):
        cloud = lift_depth_map(maps[c], map_k, cameras[c])
        if max_range_m is not None:  # rays longer than the range give no target
            cloud = cloud.select((cloud.points_ego - cloud.origins_ego).norm(dim=1) <= max_range_m)
        reference[c] = depth_targets(
            cloud.points_ego, cameras[c : c + 1], input_k[None], input_hw, stride=8
        )[0]
    assert (ours > 0).sum() > 0.15 * ours.numel()
    if max_range_m is not None:  # the far half gives no target, unlike without a range
        unlimited = map_depth_targets(
            maps, map_k.expand(2, 3, 3), input_k.expand(2, 3, 3), input_hw, 8
        )
        assert (ours == 0).sum() > (unlimited == 0).sum() + 0.1 * ours.numel()
    torch.testing.assert_close(ours, reference, atol=1e-4, rtol=1e-5)
