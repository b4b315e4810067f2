import torch

from queryocc_pl.geometry import in_image, project, scale_crop_intrinsics, unproject


def _make_intrinsics() -> torch.Tensor:
    return torch.tensor(
        [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]], dtype=torch.float64
    )


def test_project_unproject_round_trip() -> None:
    intrinsics = _make_intrinsics()
    points_cam = torch.tensor(
        [[0.0, 0.0, 10.0], [1.0, -2.0, 5.0], [-3.0, 0.5, 40.0]], dtype=torch.float64
    )
    uv_px, depth_m = project(points_cam, intrinsics)
    assert uv_px[0].tolist() == [816.3, 491.5]
    assert depth_m.tolist() == [10.0, 5.0, 40.0]
    torch.testing.assert_close(unproject(uv_px, depth_m, intrinsics), points_cam)


def test_in_image_bounds() -> None:
    uv = torch.tensor([[0.0, 0.0], [1599.9, 899.9], [1600.0, 10.0], [-0.1, 5.0]])
    assert in_image(uv, 1600, 900).tolist() == [True, True, False, False]


def test_resize_then_crop_moves_pixels_consistently() -> None:
    intrinsics = _make_intrinsics()
    point_cam = torch.tensor([[2.0, 1.0, 20.0]], dtype=torch.float64)
    uv_full, _ = project(point_cam, intrinsics)
    scale = 0.44
    new = scale_crop_intrinsics(intrinsics, scale, scale, crop_left_px=0.0, crop_top_px=140.0)
    uv_new, _ = project(point_cam, new)
    expected = uv_full * scale - torch.tensor([0.0, 140.0], dtype=torch.float64)
    torch.testing.assert_close(uv_new, expected)
