"""Lift-contract-splat: frustum geometry, masking and a per-point Python reference."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.model.config import LCSConfig
from queryocc_pl.model.lift_contract_splat import LiftContractSplat, make_depth_bins
from queryocc_pl.model.splat import BEVGridSpec


def _make_forward_camera(cx: float = 72.0, cy: float = 40.0) -> tuple[torch.Tensor, torch.Tensor]:
    """One camera 1.6 m up looking along ego +x; (cx, cy) is a stride-16 pixel centre."""
    intrinsics = torch.tensor([[50.0, 0.0, cx], [0.0, 50.0, cy], [0.0, 0.0, 1.0]])
    ego_SE3_cam = torch.eye(4)
    ego_SE3_cam[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    ego_SE3_cam[:3, 3] = torch.tensor([0.0, 0.0, 1.6])
    return intrinsics[None, None], ego_SE3_cam[None, None]


def _make_lcs(**overrides: object) -> LiftContractSplat:
    config = replace(LCSConfig(n_depth_bins=8, grid_size=32, fourier_bands=2), **overrides)
    torch.manual_seed(0)
    return LiftContractSplat(config, channels=4)


def test_depth_bins_layouts() -> None:
    log_linear = make_depth_bins(LCSConfig(n_depth_bins=8))
    assert log_linear[0].item() == pytest.approx(1.0)
    assert log_linear[-2:].tolist() == pytest.approx([100.0, 180.0])
    uniform = make_depth_bins(LCSConfig(depth_bins="uniform", n_depth_bins=5, d_max_m=41.0))
    assert uniform.tolist() == pytest.approx([1.0, 11.0, 21.0, 31.0, 41.0])


def test_frustum_centre_pixel_lifts_along_ego_x() -> None:
    lcs = _make_lcs()
    intrinsics, ego_SE3_cam = _make_forward_camera()
    points = lcs.frustum_points((4, 8), intrinsics, ego_SE3_cam)  # image 64 x 128
    assert points.shape == (1, 1, 4, 8, 8, 3)
    # Pixel centre (72, 40) is feature cell (row 2, col 4): on the optical axis.
    axis = points[0, 0, 2, 4]
    expected = torch.stack([lcs.depth_bins_m, torch.zeros(8), torch.full((8,), 1.6)], -1)
    assert torch.allclose(axis, expected, atol=1e-4)
    # One column to the right (u = 88 px) is 16 / 50 of the depth to the ego right (-y).
    assert torch.allclose(points[0, 0, 2, 5, :, 1], -0.32 * lcs.depth_bins_m, atol=1e-4)


def test_stride_8_frustum_lifts_stride_8_pixel_centres() -> None:
    config = LCSConfig(n_depth_bins=8, grid_size=32, fourier_bands=2)
    lcs = LiftContractSplat(config, channels=4, feature_stride=8)
    # (68, 36) = 8 * (8.5, 4.5): the centre of stride-8 cell (row 4, col 8).
    intrinsics, ego_SE3_cam = _make_forward_camera(cx=68.0, cy=36.0)
    points = lcs.frustum_points((8, 16), intrinsics, ego_SE3_cam)  # image 64 x 128
    assert points.shape == (1, 1, 8, 16, 8, 3)
    axis = points[0, 0, 4, 8]
    expected = torch.stack([lcs.depth_bins_m, torch.zeros(8), torch.full((8,), 1.6)], -1)
    assert torch.allclose(axis, expected, atol=1e-4)
    # One cell to the right is 8 px: 8 / 50 of the depth to the ego right; one row down, 8 / 50
    # of the depth lower.
    assert torch.allclose(points[0, 0, 4, 9, :, 1], -0.16 * lcs.depth_bins_m, atol=1e-4)
    assert torch.allclose(points[0, 0, 5, 8, :, 2], 1.6 - 0.16 * lcs.depth_bins_m, atol=1e-4)


def _lift(lcs: LiftContractSplat, features, mask, intrinsics, ego_SE3_cam, cam_time_s):
    """``lcs`` on a rig of these cameras (its images, which the LCS does not read, zeros)."""
    b, n, _, h, w = features.shape
    s = lcs.feature_stride
    images = torch.zeros(b, n, 3, h * s, w * s)
    return lcs(features, CameraRig(images, mask, intrinsics, ego_SE3_cam, cam_time_s))


def test_raw_lss_splat_equals_per_point_python_loop() -> None:
    lcs = _make_lcs(point_encoding=False, z_range_m=(-1.0, 3.0))
    intrinsics, ego_SE3_cam = _make_forward_camera()
    features = torch.randn(1, 1, 4, 4, 8)
    mask = torch.ones(1, 1, dtype=torch.bool)
    out = _lift(lcs, features, mask, intrinsics, ego_SE3_cam, torch.zeros(1, 1))
    assert out.bev.shape == (1, 4, 32, 32)
    assert out.depth_logits.shape == (1, 1, 8, 4, 8)
    net_out = lcs.depth_net(features[0])  # (1, 8 + 4, 4, 8)
    probs = net_out[0, :8].softmax(0)
    context = net_out[0, 8:]
    points = lcs.frustum_points((4, 8), intrinsics, ego_SE3_cam)[0, 0]
    grid = BEVGridSpec(grid_size=32)
    expected = torch.zeros(4, 32, 32)
    n_kept = 0
    for row in range(4):
        for col in range(8):
            for d in range(8):
                x, y, z = points[row, col, d].tolist()
                if not -1.0 <= z < 3.0:
                    continue
                ix = int(grid.cell_index(grid.to_unit(torch.tensor(x))))
                iy = int(grid.cell_index(grid.to_unit(torch.tensor(y))))
                expected[:, ix, iy] += probs[d, row, col] * context[:, row, col]
                n_kept += 1
    assert 0 < n_kept < 4 * 8 * 8  # some points fall outside the height range
    assert torch.allclose(out.bev[0], expected, atol=1e-5)


def test_masked_camera_and_height_range_contribute_nothing() -> None:
    intrinsics, ego_SE3_cam = _make_forward_camera()
    features = torch.randn(1, 1, 4, 4, 8)
    for point_encoding in (False, True):
        lcs = _make_lcs(point_encoding=point_encoding)
        padded = _lift(
            lcs,
            features,
            torch.zeros(1, 1, dtype=torch.bool),
            intrinsics,
            ego_SE3_cam,
            torch.zeros(1, 1),
        )
        assert padded.bev.abs().max().item() == 0.0
        high = _make_lcs(point_encoding=point_encoding, z_range_m=(10.0, 20.0))
        out = _lift(
            high,
            features,
            torch.ones(1, 1, dtype=torch.bool),
            intrinsics,
            ego_SE3_cam,
            torch.zeros(1, 1),
        )
        # Only far points of the rows above the horizon reach 10..20 m height: exactly their cells.
        points = high.frustum_points((4, 8), intrinsics, ego_SE3_cam).reshape(-1, 3)
        kept = points[(points[:, 2] >= 10.0) & (points[:, 2] < 20.0)]
        grid = high.grid
        cells = grid.cell_index(grid.to_unit(kept[:, :2]))
        expected_cells = {tuple(c) for c in cells.tolist()}
        occupied = (out.bev[0].abs().sum(0) > 0).nonzero().tolist()
        assert 0 < len(kept) < 4 * 8 * 8
        assert {tuple(c) for c in occupied} == expected_cells


def test_point_encoding_sees_capture_time() -> None:
    lcs = _make_lcs(point_encoding=True)
    intrinsics, ego_SE3_cam = _make_forward_camera()
    features = torch.randn(1, 1, 4, 4, 8)
    mask = torch.ones(1, 1, dtype=torch.bool)
    early = _lift(lcs, features, mask, intrinsics, ego_SE3_cam, torch.full((1, 1), -0.5)).bev
    late = _lift(lcs, features, mask, intrinsics, ego_SE3_cam, torch.full((1, 1), 0.5)).bev
    assert (early - late).abs().max().item() > 1e-4
