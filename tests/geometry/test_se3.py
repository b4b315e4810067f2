import math

import numpy as np
import pytest
import torch

from queryocc_pl.geometry import (
    UNIT_ROTATION_TOLERANCE,
    check_rotation_matrix,
    rotation_from_quaternion_wxyz,
    se3_apply,
    se3_compose,
    se3_from_rotation_translation,
    se3_inverse,
    se3_translation,
    unit_quaternion_wxyz,
)


def _make_random_se3(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    quat = torch.randn(n, 4, generator=g, dtype=torch.float64)
    translation = torch.randn(n, 3, generator=g, dtype=torch.float64) * 10
    return se3_from_rotation_translation(rotation_from_quaternion_wxyz(quat), translation)


def test_quaternion_yaw_90_degrees() -> None:
    half = math.pi / 4
    quat = torch.tensor([math.cos(half), 0.0, 0.0, math.sin(half)], dtype=torch.float64)
    rotation = rotation_from_quaternion_wxyz(quat)
    expected = torch.tensor(
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64
    )
    torch.testing.assert_close(rotation, expected)


def test_rotations_are_orthonormal() -> None:
    rotation = _make_random_se3(16)[:, :3, :3]
    eye = torch.eye(3, dtype=torch.float64).expand(16, 3, 3)
    torch.testing.assert_close(rotation @ rotation.transpose(-1, -2), eye)
    torch.testing.assert_close(torch.linalg.det(rotation), torch.ones(16, dtype=torch.float64))


def test_inverse_and_compose_round_trip() -> None:
    ego_SE3_cam = _make_random_se3(8, seed=1)
    cam_SE3_ego = se3_inverse(ego_SE3_cam)
    torch.testing.assert_close(cam_SE3_ego, torch.linalg.inv(ego_SE3_cam))
    eye = torch.eye(4, dtype=torch.float64).expand(8, 4, 4)
    torch.testing.assert_close(se3_compose(ego_SE3_cam, cam_SE3_ego), eye)
    points_cam = torch.randn(8, 100, 3, dtype=torch.float64)
    points_back = se3_apply(cam_SE3_ego, se3_apply(ego_SE3_cam, points_cam))
    torch.testing.assert_close(points_back, points_cam)


def test_apply_matches_homogeneous_product_and_translation() -> None:
    city_SE3_ego = _make_random_se3(1, seed=2)[0]
    points = torch.randn(5, 3, dtype=torch.float64)
    homogeneous = torch.cat([points, torch.ones(5, 1, dtype=torch.float64)], dim=1)
    expected = (city_SE3_ego @ homogeneous.T).T[:, :3]
    torch.testing.assert_close(se3_apply(city_SE3_ego, points), expected)
    origin = se3_apply(city_SE3_ego, torch.zeros(1, 3, dtype=torch.float64))[0]
    torch.testing.assert_close(se3_translation(city_SE3_ego), origin)


def test_a_stored_quaternion_is_validated_not_repaired() -> None:
    quat = np.array([0.5, -0.5, 0.5, -0.5])
    np.testing.assert_array_equal(unit_quaternion_wxyz(quat, "rec"), quat)
    # within the tolerance: normalised (float32 storage, rounding)
    nearly = quat * (1.0 + 0.5 * UNIT_ROTATION_TOLERANCE)
    np.testing.assert_allclose(unit_quaternion_wxyz(nearly, "rec"), quat, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match=r"^rec: rotation quaternion .* has norm 0\.866025"):
        unit_quaternion_wxyz([0.5, -0.5, 0.5, 0.0], "rec")  # a component zeroed
    with pytest.raises(ValueError, match=r"has norm 1\.0002"):
        unit_quaternion_wxyz(quat * (1.0 + 2 * UNIT_ROTATION_TOLERANCE), "rec")
    with pytest.raises(ValueError, match="has norm nan"):
        unit_quaternion_wxyz([np.nan, 0.0, 0.0, 1.0], "rec")
    with pytest.raises(ValueError, match=r"expected a \(w, x, y, z\) rotation quaternion"):
        unit_quaternion_wxyz([1.0, 0.0, 0.0], "rec")


def test_a_table_of_quaternions_names_its_bad_rows() -> None:
    table = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.6, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    with pytest.raises(
        ValueError,
        match=r"^poses\.feather: 1 rotation quaternion\(s\) are not unit .*: \[20\] have "
        r"norm\(s\) \[0\.6\]",
    ):
        unit_quaternion_wxyz(table, "poses.feather", np.array([10, 20, 30]))
    assert unit_quaternion_wxyz(table[[0, 2]], "poses.feather").shape == (2, 4)


def test_a_rotation_matrix_from_data_must_be_orthonormal_and_proper() -> None:
    rotation = _make_random_se3(1)[0, :3, :3].numpy()
    np.testing.assert_array_equal(check_rotation_matrix(rotation, "cam"), rotation)
    with pytest.raises(
        ValueError, match=r"^cam: not a rotation matrix \(max \|R\^T R - I\| = 0\.2"
    ):
        check_rotation_matrix(rotation * 1.1, "cam")
    with pytest.raises(ValueError, match=r"det -1\.0\)"):
        check_rotation_matrix(np.diag([1.0, 1.0, -1.0]), "cam")  # a reflection
