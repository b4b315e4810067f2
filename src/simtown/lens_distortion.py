"""Distorted camera images from the pinhole renderer: simtown's stand-in for real lenses.

The renderer draws ideal pinhole images. A distorted image of a camera with intrinsics ``K`` and
coefficients ``D`` is made by remapping a pinhole image: for every distorted pixel, its
undistorted position (``cv2.undistortPointsIter`` / ``cv2.fisheye.undistortPoints``, iterated to
1e-12) is looked up in the pinhole image and sampled bilinearly (``cv2.remap``). A barrel or
fisheye lens sees beyond the pinhole frame of the same ``K``, so the pinhole image is rendered on
a larger canvas (the same focal lengths, the principal point moved by the margin, at most
``MAX_MARGIN`` image sizes on each side) that covers every undistorted position.

Pixel convention: simtown's intrinsics are the project's (top-left pixel centre at
``(0.5, 0.5)``); OpenCV gets them shifted by half a pixel
(:func:`queryocc_pl.geometry.undistortion.opencv_camera_matrix`).
"""

from __future__ import annotations

import dataclasses
from typing import Final

import cv2
import numpy as np

from queryocc_pl.geometry.undistortion import CameraLens, opencv_camera_matrix
from simtown.rig import CameraCalibration

#: undistorted positions are iterated until they move less than this (px) or 100 times
_CRITERIA: Final[tuple[int, int, float]] = (
    cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12,
)  # fmt: skip
#: the largest canvas margin on each side, in image widths / heights
MAX_MARGIN: Final[float] = 1.0
#: the lenses of a distorted export: a barrel radial-tangential lens on the front cameras
#: (k1 k2 p1 p2 k3) and a fisheye on the back ones (k1..k4), both as calibrated wide lenses are
FRONT_OPENCV: Final[tuple[float, ...]] = (-0.22, 0.05, 0.0008, -0.0005, -0.004)
BACK_FISHEYE: Final[tuple[float, ...]] = (0.03, -0.008, 0.002, -0.0004)


def export_lens(channel: str) -> tuple[str, tuple[float, ...]]:
    """``(model, coefficients)`` of a camera in a distorted export (front: opencv, else
    fisheye)."""
    return ("opencv", FRONT_OPENCV) if "FRONT" in channel else ("fisheye", BACK_FISHEYE)


def undistorted_positions(lens: CameraLens) -> np.ndarray:
    """``(h, w, 2)`` float64: every distorted pixel centre's undistorted position (OpenCV
    convention, pixels of the pinhole image of the same ``K``)."""
    k_cv = opencv_camera_matrix(lens.intrinsics)
    cols, rows = np.meshgrid(np.arange(lens.width_px), np.arange(lens.height_px))
    points = np.stack([cols, rows], -1).reshape(-1, 1, 2).astype(np.float64)
    coefficients = np.asarray(lens.distortion, dtype=np.float64)
    if lens.model == "fisheye":
        out = cv2.fisheye.undistortPoints(points, k_cv, coefficients, P=k_cv, criteria=_CRITERIA)
    else:
        out = cv2.undistortPointsIter(points, k_cv, coefficients, None, k_cv, _CRITERIA)
    return out.reshape(lens.height_px, lens.width_px, 2)


@dataclasses.dataclass(frozen=True)
class DistortedView:
    """How one distorted camera is rendered: the pinhole canvas and the remap into it.

    Attributes:
        canvas: the pinhole camera to render (``camera`` with a margin on each side).
        map_x, map_y: ``(h, w)`` float32: each distorted pixel's position in the canvas.
    """

    canvas: CameraCalibration
    map_x: np.ndarray
    map_y: np.ndarray

    def distort(self, canvas_rgb: np.ndarray) -> np.ndarray:
        """The distorted ``(h, w, 3)`` uint8 image from the rendered canvas."""
        return cv2.remap(
            canvas_rgb, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )


def distorted_view(camera: CameraCalibration, lens: CameraLens) -> DistortedView:
    """The canvas and remap that render ``camera`` (pinhole ``K``) through ``lens`` (same ``K``)."""
    positions = undistorted_positions(lens)
    w, h = camera.width_px, camera.height_px
    cap = np.array([MAX_MARGIN * w, MAX_MARGIN * h])
    low = np.clip(np.ceil(-positions.reshape(-1, 2).min(0)) + 1, 0, cap).astype(int)
    high = np.clip(np.ceil(positions.reshape(-1, 2).max(0) - [w - 1, h - 1]) + 1, 0, cap)
    high = high.astype(int)
    intrinsics = camera.intrinsics.copy()
    intrinsics[0, 2] += low[0]
    intrinsics[1, 2] += low[1]
    canvas = dataclasses.replace(
        camera,
        intrinsics=intrinsics,
        width_px=int(w + low[0] + high[0]),
        height_px=int(h + low[1] + high[1]),
    )
    shifted = (positions + low).astype(np.float32)
    return DistortedView(canvas, shifted[..., 0].copy(), shifted[..., 1].copy())
