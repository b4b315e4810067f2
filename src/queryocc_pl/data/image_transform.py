"""Resize/crop of camera images to the network input size, with the intrinsics that go with it.

The image is scaled so that it covers the target size (scale = max of the two ratios), then
cropped: horizontally centred, vertically keeping the bottom (the sky at the top carries the
least signal), as BEVDet-style pipelines do for nuScenes (1600x900 -> 704x396 -> 704x256).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Final

import cv2
import numpy as np
import torch
from torch import Tensor

from queryocc_pl.geometry import scale_crop_intrinsics

#: ImageNet statistics, which the timm backbones' pretrained weights expect (RGB, 0..1 scale).
IMAGENET_MEAN: Final[tuple[float, float, float]] = (0.485, 0.456, 0.406)
IMAGENET_STD: Final[tuple[float, float, float]] = (0.229, 0.224, 0.225)


class ImageReadError(OSError):
    """An image file is missing or cannot be decoded."""


@dataclass(frozen=True)
class ResizeCrop:
    """Geometry of one resize + crop from ``(width_in, height_in)`` to ``(width_out, height_out)``."""

    scale: float
    crop_left_px: int
    crop_top_px: int
    width_out: int
    height_out: int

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
        )

    def intrinsics(self, intrinsics: Tensor) -> Tensor:
        """Intrinsics of the output image from those of the input image."""
        return scale_crop_intrinsics(
            intrinsics, self.scale, self.scale, float(self.crop_left_px), float(self.crop_top_px)
        )

    def apply(self, image: np.ndarray, interpolation: int = cv2.INTER_AREA) -> np.ndarray:
        """Resize then crop an ``(h, w[, c])`` array."""
        height_in, width_in = image.shape[:2]
        resized = cv2.resize(
            image,
            (round(width_in * self.scale), round(height_in * self.scale)),
            interpolation=interpolation,
        )
        top, left = self.crop_top_px, self.crop_left_px
        return resized[top : top + self.height_out, left : left + self.width_out]


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an image file as ``(h, w, 3)`` uint8 RGB; a missing or corrupt file names itself."""
    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"image file is missing: {path}")
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise ImageReadError(f"image file cannot be decoded (corrupt or not an image): {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def normalise(image_rgb: np.ndarray) -> Tensor:
    """``(h, w, 3)`` uint8 RGB -> ``(3, h, w)`` float32 normalised with ImageNet statistics."""
    tensor = torch.from_numpy(np.ascontiguousarray(image_rgb)).permute(2, 0, 1).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return (tensor - mean) / std
