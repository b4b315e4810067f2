"""Lens distortion: a recorded camera's lens model and its undistortion to a pinhole image.

The network's lift and every projection of the project assume pinhole cameras
(:mod:`queryocc_pl.geometry.pinhole`). A real rig's lenses distort; their images are undistorted
once, with OpenCV, before anything else sees them. Two models, as OpenCV calibrates them:

* ``opencv``: radial-tangential, ``k1 k2 p1 p2 [k3 [k4 k5 k6]]`` (``cv2.calibrateCamera``);
* ``fisheye``: OpenCV's equidistant fisheye, ``k1 k2 k3 k4`` (``cv2.fisheye.calibrate``);

and ``pinhole`` (no coefficients), which is left untouched.

The undistorted image keeps the camera's intrinsics ``K`` and its size: every pixel of the pinhole
image takes the colour of the recorded image at its distorted position
(``cv2.initUndistortRectifyMap`` / ``cv2.fisheye.initUndistortRectifyMap`` with the new camera
matrix ``K``, then ``cv2.remap``, bilinear). For barrel and fisheye lenses (the usual ones) every
such position lies inside the recorded image, so nothing is black; the periphery that the lens
sees beyond the pinhole frame is cut. A pincushion lens leaves black corners.

Pixel convention: the project's intrinsics put the centre of the top-left pixel at
``(0.5, 0.5)`` (:mod:`queryocc_pl.geometry.pinhole`), OpenCV's at ``(0, 0)``; the OpenCV calls
get ``K`` with ``cx, cy`` shifted by half a pixel, so the two conventions describe one camera.
The maps are computed once per lens and kept (:attr:`CameraLens.maps`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Final

import cv2
import numpy as np
from jaxtyping import Float32, Float64, UInt8

from queryocc_pl.errors import QueryOccInputError

#: lens model -> the accepted numbers of distortion coefficients
DISTORTION_LENGTHS: Final[dict[str, tuple[int, ...]]] = {
    "pinhole": (0,),
    "opencv": (4, 5, 8),
    "fisheye": (4,),
}
#: how each model's coefficients read, for errors and the docs
DISTORTION_NAMES: Final[dict[str, str]] = {
    "pinhole": "none",
    "opencv": "k1 k2 p1 p2 [k3 [k4 k5 k6]] (OpenCV radial-tangential)",
    "fisheye": "k1 k2 k3 k4 (OpenCV fisheye)",
}


def opencv_camera_matrix(intrinsics: Float64[np.ndarray, "3 3"]) -> Float64[np.ndarray, "3 3"]:
    """``K`` in OpenCV's pixel convention (pixel centres at integers) from the project's
    (centres at ``+0.5``): the principal point moves half a pixel up and left."""
    out = np.array(intrinsics, dtype=np.float64)
    out[0, 2] -= 0.5
    out[1, 2] -= 0.5
    return out


@dataclass(frozen=True)
class CameraLens:
    """One camera's lens: model, intrinsics, coefficients and image size.

    Attributes:
        model: ``pinhole``, ``opencv`` or ``fisheye``.
        intrinsics: ``(3, 3)`` float64 ``K`` of the recorded image (project convention), px.
        distortion: the model's coefficients (:data:`DISTORTION_LENGTHS`).
        width_px, height_px: the recorded image size; the undistorted image has the same.

    Raises:
        QueryOccInputError: an unknown model, a wrong number of coefficients, non-finite values,
            a non-positive focal length or size (the caller adds the file and camera).
    """

    model: str
    intrinsics: np.ndarray
    distortion: tuple[float, ...]
    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        if self.model not in DISTORTION_LENGTHS:
            raise QueryOccInputError(
                f"lens model {self.model!r}: expected one of {list(DISTORTION_LENGTHS)}"
            )
        lengths = DISTORTION_LENGTHS[self.model]
        if len(self.distortion) not in lengths:
            raise QueryOccInputError(
                f"model {self.model} takes {' or '.join(map(str, lengths))} distortion "
                f"coefficient(s) ({DISTORTION_NAMES[self.model]}), got {len(self.distortion)}: "
                f"{list(self.distortion)}"
            )
        k = self.intrinsics
        if (
            k.shape != (3, 3)
            or not np.isfinite(k).all()
            or k[0, 0] <= 0
            or k[1, 1] <= 0
            or not np.isfinite(self.distortion).all()
        ):
            raise QueryOccInputError(
                f"invalid intrinsics {k.tolist()} or distortion {list(self.distortion)}: finite "
                "values and positive focal lengths expected"
            )
        if self.width_px <= 0 or self.height_px <= 0:
            raise QueryOccInputError(f"invalid image size {self.width_px}x{self.height_px}")

    @property
    def is_distorted(self) -> bool:
        """Whether images need undistorting (a model other than ``pinhole``)."""
        return self.model != "pinhole"

    @property
    def pinhole_intrinsics(self) -> Float64[np.ndarray, "3 3"]:
        """``K`` of the undistorted image: the recorded ``K`` (see the module docstring)."""
        return np.array(self.intrinsics, dtype=np.float64)

    @cached_property
    def maps(self) -> tuple[Float32[np.ndarray, "h w"], Float32[np.ndarray, "h w"]]:
        """``(map_x, map_y)``: for every pixel of the undistorted image, the position of its
        centre in the recorded image (OpenCV convention), computed once."""
        k_cv = opencv_camera_matrix(self.intrinsics)
        coefficients = np.asarray(self.distortion, dtype=np.float64)
        size = (self.width_px, self.height_px)
        if self.model == "fisheye":
            return cv2.fisheye.initUndistortRectifyMap(
                k_cv, coefficients, np.eye(3), k_cv, size, cv2.CV_32FC1
            )
        return cv2.initUndistortRectifyMap(k_cv, coefficients, None, k_cv, size, cv2.CV_32FC1)

    def undistort(self, image: UInt8[np.ndarray, "h w 3"]) -> UInt8[np.ndarray, "h w 3"]:
        """The pinhole image (``K`` = :attr:`pinhole_intrinsics`) of a recorded ``image``
        (bilinear; positions outside the recorded image are black). A pinhole lens returns
        ``image`` itself.

        Raises:
            QueryOccInputError: ``image`` is not the lens's ``width_px x height_px``.
        """
        if not self.is_distorted:
            return image
        if image.shape[:2] != (self.height_px, self.width_px):
            raise QueryOccInputError(
                f"image is {image.shape[1]}x{image.shape[0]}, the lens is calibrated for "
                f"{self.width_px}x{self.height_px}"
            )
        map_x, map_y = self.maps
        return cv2.remap(
            image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
