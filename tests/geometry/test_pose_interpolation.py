"""interpolate_poses against a plain per-query reference (the slerp formula on quaternions, a
hand lerp) and against the AV2 index's own pose interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from pyquaternion import Quaternion

from queryocc_pl.data.av2_index import interpolate_pose
from queryocc_pl.geometry.pose_interpolation import interpolate_poses

BASE_NS = 1_700_000_000_000_000_000  # epoch nanoseconds: beyond float64's exact integers


def _make_pose_stream(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` poses at irregular times (5..15 ms apart) turning up to ~30 deg between poses."""
    rng = np.random.default_rng(seed)
    times = BASE_NS + np.cumsum(rng.integers(5_000_000, 15_000_000, n)).astype(np.int64)
    poses = np.tile(np.eye(4), (n, 1, 1))
    rotation = Quaternion()
    for i in range(n):
        axis = rng.normal(size=3)
        rotation = (
            Quaternion(axis=axis / np.linalg.norm(axis), angle=rng.uniform(0, 0.5)) * rotation
        )
        poses[i, :3, :3] = rotation.rotation_matrix
        poses[i, :3, 3] = rng.normal(size=3) * 100.0 + 4000.0
    return times, poses


def _reference(times: np.ndarray, poses: np.ndarray, query_ns: int) -> np.ndarray:
    """One query the plain way: find the bracket, slerp with pyquaternion, lerp the position."""
    i = int(np.searchsorted(times, query_ns, side="right")) - 1
    i = min(i, len(times) - 2)
    w = (query_ns - int(times[i])) / (int(times[i + 1]) - int(times[i]))
    q0 = Quaternion(matrix=poses[i, :3, :3]).q
    q1 = Quaternion(matrix=poses[i + 1, :3, :3]).q
    if np.dot(q0, q1) < 0:  # the short way round
        q1 = -q1
    theta = np.arccos(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if theta < 1e-12:
        q = q0
    else:  # the slerp formula itself (pyquaternion's slerp lerps nearby quaternions: 1e-7 off)
        q = (np.sin((1 - w) * theta) * q0 + np.sin(w * theta) * q1) / np.sin(theta)
    out = np.eye(4)
    out[:3, :3] = Quaternion(q).rotation_matrix
    out[:3, 3] = (1 - w) * poses[i, :3, 3] + w * poses[i + 1, :3, 3]
    return out


def test_matches_the_plain_reference_between_and_at_recorded_times() -> None:
    times, poses = _make_pose_stream(20)
    rng = np.random.default_rng(1)
    queries = np.sort(rng.integers(times[0], times[-1], 200)).astype(np.int64)
    queries = np.concatenate([queries, times])  # the recorded times themselves
    got = interpolate_poses(times, poses, queries)
    assert got.shape == (220, 4, 4)
    expected = np.stack([_reference(times, poses, int(q)) for q in queries])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[200:], poses, rtol=0, atol=1e-12)
    # rigid results: orthonormal rotations, last row 0 0 0 1
    rotations = got[:, :3, :3]
    np.testing.assert_allclose(
        rotations @ rotations.transpose(0, 2, 1), np.tile(np.eye(3), (220, 1, 1)), atol=1e-12
    )
    np.testing.assert_array_equal(got[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (220, 1)))


def test_midpoint_of_a_quarter_turn_is_an_eighth_turn() -> None:
    times = np.array([0, 1_000], dtype=np.int64)
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, :3] = Quaternion(axis=[0, 0, 1], degrees=90).rotation_matrix
    poses[1, :3, 3] = [2.0, -4.0, 6.0]
    mid = interpolate_poses(times, poses, np.array([500], dtype=np.int64))[0]
    np.testing.assert_allclose(
        mid[:3, :3], Quaternion(axis=[0, 0, 1], degrees=45).rotation_matrix, atol=1e-12
    )
    np.testing.assert_allclose(mid[:3, 3], [1.0, -2.0, 3.0], atol=1e-12)


def test_agrees_with_the_av2_index_interpolation() -> None:
    times, poses = _make_pose_stream(12, seed=3)
    queries = times[0] + (np.arange(37) * (times[-1] - times[0])) // 36
    got = interpolate_poses(times, poses, queries)
    for q, pose in zip(queries, got, strict=True):
        # the AV2 slerp lerps quaternions less than ~1.8 deg apart: 1e-7 off there
        np.testing.assert_allclose(pose, interpolate_pose(times, poses, int(q), "av2"), atol=1e-6)


def test_keeps_the_query_shape_and_a_single_pose() -> None:
    times, poses = _make_pose_stream(5)
    grid = np.stack([times[:2], times[2:4]])
    assert interpolate_poses(times, poses, grid).shape == (2, 2, 4, 4)
    one = interpolate_poses(times[:1], poses[:1], times[:1].repeat(3))
    np.testing.assert_array_equal(one, np.repeat(poses[:1], 3, axis=0))


def test_refuses_extrapolation_and_unordered_times() -> None:
    times, poses = _make_pose_stream(4)
    with pytest.raises(
        ValueError, match=r"^poses.csv: 1 time\(s\) outside the recorded poses' span"
    ):
        interpolate_poses(times, poses, np.array([times[-1] + 1]), what="poses.csv")
    with pytest.raises(ValueError, match=r"time 2 .* follows"):
        interpolate_poses(times[[0, 2, 1, 3]], poses, times[:1])
    with pytest.raises(ValueError, match=r"expected n >= 1 times"):
        interpolate_poses(times, poses[:3], times[:1])
