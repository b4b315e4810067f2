"""Resize/crop of camera images to the network input size, with the intrinsics that go with it.

The image is scaled so that it covers the target size (scale = max of the two ratios), then
cropped: horizontally centred, vertically keeping the bottom (the sky at the top carries the
least signal), as BEVDet-style pipelines do for nuScenes (1600x900 -> 704x396 -> 704x256).

When the output is at most half the stored size (the paper's 224x704 from nuScenes' 1600x900:
scale 0.44), a JPEG is decoded at 1/2 or 1/4 scale by libjpeg's DCT scaling
(``cv2.IMREAD_REDUCED_COLOR_*``: less decode and resize work) and resized from there to the same
resized size, so the geometry (and the intrinsics) are those of the full-size path.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Final

import cv2
import numpy as np
import torch
from torch import Tensor

from queryocc_pl.errors import InputFileError
from queryocc_pl.geometry import scale_crop_intrinsics

#: ImageNet statistics, which the timm backbones' pretrained weights expect (RGB, 0..1 scale).
IMAGENET_MEAN: Final[tuple[float, float, float]] = (0.485, 0.456, 0.406)
IMAGENET_STD: Final[tuple[float, float, float]] = (0.229, 0.224, 0.225)


class ImageReadError(InputFileError):
    """An image file is missing or cannot be decoded."""


@dataclass(frozen=True)
class ResizeCrop:
    """Geometry of one resize + crop from ``(width_in, height_in)`` to ``(width_out, height_out)``."""

    scale: float
    crop_left_px: int
    crop_top_px: int
    width_out: int
    height_out: int
    #: the stored size the geometry was fitted to (0: take it from the image given to apply)
    width_in: int = 0
    height_in: int = 0

    @classmethod
    def fit(cls, width_in: int, height_in: int, width_out: int, height_out: int) -> ResizeCrop:
        if min(width_in, height_in, width_out, height_out) <= 0:
            raise ValueError(
                f"image sizes must be positive, got in {width_in}x{height_in}, out {width_out}x{height_out}"
            )
        scale = max(width_out / width_in, height_out / height_in)
        resized_w = round(width_in * scale)
        resized_h = round(height_in * scale)
        return cls(
            scale=scale,
            crop_left_px=(resized_w - width_out) // 2,
            crop_top_px=resized_h - height_out,
            width_out=width_out,
            height_out=height_out,
            width_in=width_in,
            height_in=height_in,
        )

    @property
    def decode_reduction(self) -> int:
        """The largest JPEG decode reduction (1, 2 or 4) that still leaves at least the resized
        size: the largest ``f`` with ``scale * f <= 1`` (1 when the stored size is unknown). Not 8:
        libjpeg's 1/8 decode keeps only each 8x8 block's mean, visibly coarser than area
        resizing (tested at 1/2 and 1/4: within 1 level of 255 at the 99th percentile)."""
        if not (self.width_in and self.height_in):
            return 1
        return next((f for f in (4, 2) if self.scale * f <= 1.0), 1)

    def intrinsics(self, intrinsics: Tensor) -> Tensor:
        """Intrinsics of the output image from those of the input image."""
        return scale_crop_intrinsics(
            intrinsics, self.scale, self.scale, float(self.crop_left_px), float(self.crop_top_px)
        )

    def apply(self, image: np.ndarray, interpolation: int = cv2.INTER_AREA) -> np.ndarray:
        """Resize then crop an ``(h, w[, c])`` array: the stored image, or one decoded at a
        reduction of it (resized to the same size)."""
        height_in, width_in = image.shape[:2]
        if self.width_in and self.height_in:
            width_in, height_in = self.width_in, self.height_in
        resized = cv2.resize(
            image,
            (round(width_in * self.scale), round(height_in * self.scale)),
            interpolation=interpolation,
        )
        top, left = self.crop_top_px, self.crop_left_px
        return resized[top : top + self.height_out, left : left + self.width_out]


#: decode reduction -> OpenCV flag (DCT-domain scaling for JPEG; other formats are decoded whole
#: and resized by OpenCV)
_DECODE_FLAGS: Final[dict[int, int]] = {
    1: cv2.IMREAD_COLOR,
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    8: cv2.IMREAD_REDUCED_COLOR_8,
}


def reduced_size(width_px: int, height_px: int, reduction: int) -> tuple[int, int]:
    """``(w, h)`` of an image decoded at ``1 / reduction`` (each side rounded up)."""
    return -(-width_px // reduction), -(-height_px // reduction)


def read_rgb(path: str | Path, reduction: int = 1) -> np.ndarray:
    """Read an image file as ``(h, w, 3)`` uint8 RGB, optionally decoded at ``1 / reduction``
    (1, 2, 4, 8); a missing or corrupt file names itself."""
    path = Path(path)
    if reduction not in _DECODE_FLAGS:
        raise ValueError(f"read_rgb: reduction must be 1, 2, 4 or 8, got {reduction}")
    if not path.is_file():
        raise ImageReadError(f"image file is missing: {path}")
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, _DECODE_FLAGS[reduction]) if data.size else None
    if image is None:
        raise ImageReadError(f"image file cannot be decoded (corrupt or not an image): {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def normalise(image_rgb: np.ndarray) -> Tensor:
    """``(h, w, 3)`` uint8 RGB -> ``(3, h, w)`` float32 normalised with ImageNet statistics."""
    tensor = torch.from_numpy(np.ascontiguousarray(image_rgb)).permute(2, 0, 1).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return (tensor - mean) / std
