"""Ray and point tests of the analytic primitives against a plain ray-marching reference."""

from __future__ import annotations

import numpy as np
import pytest

from simtown.primitives import (
    BOX,
    CYLINDER,
    ELLIPSOID,
    Primitives,
    contains_local,
    intersect_all,
    normals_at,
    ray_distance,
    to_local,
)


def _make_prims(kinds: list[int], centres: list, halves: list, yaws: list[float]) -> Primitives:
    n = len(kinds)
    return Primitives(
        kind=np.array(kinds, np.int8),
        centre_m=np.array(centres, float),
        half_m=np.array(halves, float),
        yaw_rad=np.array(yaws, float),
        train_id=np.arange(n, dtype=np.int16),
        object_id=np.arange(n, dtype=np.int32),
        albedo=np.full((n, 3), 0.5, np.float32),
        texture=np.zeros(n, np.int8),
    )


def _march_reference(
    prims: Primitives, index: int, origin: np.ndarray, dirs: np.ndarray
) -> np.ndarray:
    """First t (step 1 mm) at which the marched point is inside the primitive, inf if never."""
    t = np.arange(0.0, 30.0, 0.001)
    out = np.full(len(dirs), np.inf)
    for r, d in enumerate(dirs):
        points = origin + t[:, None] * d
        local = to_local(points, prims.centre_m[index], prims.yaw_rad[index])
        inside = contains_local(int(prims.kind[index]), prims.half_m[index], local)
        if inside.any():
            out[r] = t[np.argmax(inside)]
    return out


@pytest.mark.parametrize("kind", [BOX, CYLINDER, ELLIPSOID])
def test_ray_distance_matches_marching(kind: int) -> None:
    prims = _make_prims(
        [kind],
        [[8.0, 1.0, 1.2]],
        [[1.5, 0.8, 1.0]] if kind != CYLINDER else [[0.9, 0.9, 1.0]],
        [0.6],
    )
    rng = np.random.default_rng(0)
    origin = np.array([0.0, 0.0, 1.5])
    aim = prims.centre_m[0] + rng.uniform(-1.6, 1.6, (40, 3))
    dirs = aim - origin
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    fast = ray_distance(prims, 0, origin, dirs)
    ref = _march_reference(prims, 0, origin, dirs)
    assert np.isfinite(fast).sum() >= 10  # the bundle really hits the shape
    np.testing.assert_array_equal(np.isfinite(fast), np.isfinite(ref))
    hit = np.isfinite(ref)
    np.testing.assert_allclose(fast[hit], ref[hit], atol=2e-3)


def test_box_face_distance_and_normal() -> None:
    # Axis-aligned box whose near face is the plane x = 9: a ray along +x hits at t = 9.
    prims = _make_prims([BOX], [[10.0, 0.0, 1.0]], [[1.0, 2.0, 1.0]], [0.0])
    origin = np.zeros(3)
    dirs = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.1, 0.05]])
    t = ray_distance(prims, 0, origin, dirs)
    assert t[0] == pytest.approx(9.0)
    assert np.isinf(t[1])
    assert t[2] == pytest.approx(9.0)
    normal = normals_at(prims, np.array([0, 0]), origin + t[[0, 2], None] * dirs[[0, 2]])
    np.testing.assert_allclose(normal, [[-1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], atol=1e-9)


def test_rotated_box_and_cylinder_cap() -> None:
    # A box rotated by 90 degrees swaps its x/y extents; a ray down onto a cylinder hits its cap.
    prims = _make_prims(
        [BOX, CYLINDER],
        [[0.0, 10.0, 1.0], [5.0, 5.0, 1.0]],
        [[3.0, 0.5, 1.0], [0.5, 0.5, 1.0]],
        [np.pi / 2, 0.0],
    )
    t_box = ray_distance(prims, 0, np.array([0.0, 0.0, 1.0]), np.array([[0.0, 1.0, 0.0]]))
    assert t_box[0] == pytest.approx(7.0)  # 10 - 3 (the rotated long side faces the ray)
    t_cap = ray_distance(prims, 1, np.array([5.0, 5.0, 10.0]), np.array([[0.0, 0.0, -1.0]]))
    assert t_cap[0] == pytest.approx(8.0)  # top cap at z = 2
    n = normals_at(prims, np.array([1]), np.array([[5.1, 5.0, 2.0]]))
    np.testing.assert_allclose(n, [[0.0, 0.0, 1.0]], atol=1e-9)


def test_intersect_all_picks_nearest_and_ignores_inside_origin() -> None:
    prims = _make_prims(
        [BOX, BOX], [[20.0, 0.0, 0.0], [10.0, 0.0, 0.0]], [[1.0, 1.0, 1.0]] * 2, [0.0, 0.0]
    )
    t, idx = intersect_all(prims, np.zeros(3), np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]))
    assert t[0] == pytest.approx(9.0)
    assert idx[0] == 1
    assert np.isinf(t[1])
    assert idx[1] == -1
    inside = ray_distance(prims, 1, np.array([10.0, 0.0, 0.0]), np.array([[1.0, 0.0, 0.0]]))
    assert np.isinf(inside[0])


def test_bad_table_raises() -> None:
    with pytest.raises(ValueError, match="half_m"):
        _make_prims([BOX], [[0.0, 0.0, 0.0]], [[1.0, 0.0, 1.0]], [0.0])
