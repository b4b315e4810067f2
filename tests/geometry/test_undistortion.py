"""CameraLens undistortion against OpenCV's point undistortion (``cv2.undistortPoints`` /
``cv2.fisheye.undistortPoints``), for both lens models: the maps send each pinhole pixel to
the distorted position that undistortPoints takes back to it, and a dot drawn at a known
distorted position lands, in the undistorted image, where undistortPoints + K puts it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from queryocc_pl.geometry.undistortion import CameraLens, opencv_camera_matrix

WIDTH_PX, HEIGHT_PX = 320, 200
K = np.array([[180.0, 0.0, 161.3], [0.0, 178.0, 98.7], [0.0, 0.0, 1.0]])
#: mild barrel radial-tangential and fisheye lenses (as wide automotive cameras have)
LENSES = {
    "opencv": (-0.28, 0.09, 0.0012, -0.0008, -0.012),
    "fisheye": (0.06, -0.02, 0.004, -0.001),
}
CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def _make_lens(model: str) -> CameraLens:
    return CameraLens(model, K, LENSES[model], WIDTH_PX, HEIGHT_PX)


def _undistort_points(model: str, distorted_px: np.ndarray) -> np.ndarray:
    """OpenCV's undistortion of ``(n, 2)`` points (project convention in and out)."""
    k_cv = opencv_camera_matrix(K)
    points = (distorted_px - 0.5).reshape(-1, 1, 2).astype(np.float64)
    coefficients = np.array(LENSES[model])
    if model == "fisheye":
        out = cv2.fisheye.undistortPoints(points, k_cv, coefficients, P=k_cv, criteria=CRITERIA)
    else:
        out = cv2.undistortPointsIter(points, k_cv, coefficients, None, k_cv, CRITERIA)
    return out.reshape(-1, 2) + 0.5


@pytest.mark.parametrize("model", ["opencv", "fisheye"])
def test_maps_invert_undistort_points(model: str) -> None:
    lens = _make_lens(model)
    map_x, map_y = lens.maps
    assert map_x.shape == (HEIGHT_PX, WIDTH_PX)
    rows, cols = np.mgrid[0:HEIGHT_PX:7, 0:WIDTH_PX:7]
    distorted = np.stack([map_x[rows, cols], map_y[rows, cols]], -1).reshape(-1, 2) + 0.5
    pinhole = np.stack([cols, rows], -1).reshape(-1, 2) + 0.5  # pixel centres
    np.testing.assert_allclose(_undistort_points(model, distorted), pinhole, atol=2e-4)
    # a real distortion: the corners move by pixels (barrel: the source lies nearer the centre)
    corner = np.hypot(map_x[0, 0] + 0.5 - K[0, 2], map_y[0, 0] + 0.5 - K[1, 2])
    assert corner < np.hypot(0.5 - K[0, 2], 0.5 - K[1, 2]) - 5.0


def _dot_image(centres_px: np.ndarray, sigma_px: float = 1.2) -> np.ndarray:
    """An ``(h, w, 3)`` uint8 image of Gaussian dots at continuous positions (project convention)."""
    u, v = np.meshgrid(np.arange(WIDTH_PX) + 0.5, np.arange(HEIGHT_PX) + 0.5)
    image = np.zeros((HEIGHT_PX, WIDTH_PX))
    for cu, cv in centres_px:
        image += np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * sigma_px**2))
    return np.repeat(np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)[..., None], 3, -1)


def _centroid(image: np.ndarray, near_px: np.ndarray, half_px: int = 6) -> np.ndarray:
    """The intensity-weighted centre (project convention) of the dot near ``near_px``."""
    c0, r0 = (round(x - 0.5) for x in near_px)
    window = image[r0 - half_px : r0 + half_px + 1, c0 - half_px : c0 + half_px + 1, 0]
    weights = window.astype(np.float64)
    rows, cols = np.mgrid[r0 - half_px : r0 + half_px + 1, c0 - half_px : c0 + half_px + 1]
    total = weights.sum()
    return np.array([(weights * cols).sum() / total, (weights * rows).sum() / total]) + 0.5


@pytest.mark.parametrize("model", ["opencv", "fisheye"])
def test_dots_land_where_undistort_points_puts_them(model: str) -> None:
    lens = _make_lens(model)
    grid = np.stack(np.meshgrid(np.linspace(40, 280, 5), np.linspace(35, 165, 4)), -1)
    distorted = grid.reshape(-1, 2) + np.array([0.37, -0.21])  # off the pixel centres
    expected = _undistort_points(model, distorted)
    inside = (expected > 10).all(1) & (expected < [WIDTH_PX - 10, HEIGHT_PX - 10]).all(1)
    assert inside.sum() >= 16  # most dots stay well inside the pinhole frame
    undistorted = lens.undistort(_dot_image(distorted))
    found = np.stack([_centroid(undistorted, p) for p in expected[inside]])
    error_px = np.linalg.norm(found - expected[inside], axis=1)
    assert error_px.max() < 0.1, error_px  # measured 0.055
    moved_px = np.linalg.norm(expected[inside] - distorted[inside], axis=1)
    assert moved_px.max() > 5.0  # the dots did move: the test is not of an identity


def test_pinhole_is_left_untouched_and_sizes_are_checked() -> None:
    image = _dot_image(np.array([[100.2, 50.7]]))
    assert CameraLens("pinhole", K, (), WIDTH_PX, HEIGHT_PX).undistort(image) is image
    with pytest.raises(ValueError, match=r"image is 160x100, the lens is calibrated for 320x200"):
        _make_lens("opencv").undistort(image[::2, ::2])


@pytest.mark.parametrize(
    ("model", "distortion", "message"),
    [
        ("opencv", (0.1, 0.0, 0.0), r"model opencv takes 4 or 5 or 8 distortion coefficient\(s\)"),
        ("fisheye", (0.1,) * 5, r"model fisheye takes 4 .* got 5"),
        ("pinhole", (0.1,), r"model pinhole takes 0"),
        ("kannala", (), r"lens model 'kannala': expected one of"),
        ("opencv", (np.nan, 0.0, 0.0, 0.0), r"finite values"),
    ],
)
def test_bad_lenses_are_refused(model: str, distortion: tuple[float, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        CameraLens(model, K, distortion, WIDTH_PX, HEIGHT_PX)
