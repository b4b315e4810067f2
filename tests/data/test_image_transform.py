"""Input images: resize/crop geometry, and the reduced-scale JPEG decode against the full one."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from queryocc_pl.data.image_transform import ResizeCrop, read_rgb, reduced_size
from queryocc_pl.data.keyframe_dataset import read_camera_image


def _photo(path: Path, w: int = 1600, h: int = 900) -> np.ndarray:
    """A smooth, textured JPEG (gradients, blobs, a few edges), like a camera frame."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    rgb = np.stack(
        [
            127 + 100 * np.sin(x / 97.0) * np.cos(y / 53.0),
            127 + 90 * np.cos((x + y) / 71.0),
            60 + 0.1 * x + 0.05 * y,
        ],
        axis=-1,
    )
    rgb[300:420, 500:800] = (220, 30, 40)  # a "car"
    rgb[700:, :] *= 0.5  # the road
    image = np.clip(rgb, 0, 255).astype(np.uint8)
    assert cv2.imwrite(
        str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95]
    )
    return image


@pytest.mark.parametrize(
    ("out_hw", "reduction"),
    [((224, 704), 2), ((112, 352), 4), ((64, 176), 4), ((450, 800), 2), ((512, 1024), 1)],
)
def test_reduced_decode_gives_the_full_decode_picture(tmp_path, out_hw, reduction) -> None:
    path = tmp_path / "cam.jpg"
    _photo(path)
    transform = ResizeCrop.fit(1600, 900, out_hw[1], out_hw[0])
    assert transform.decode_reduction == reduction  # the largest f with scale * f <= 1
    reduced = read_rgb(path, reduction)
    assert reduced.shape[:2] == reduced_size(1600, 900, reduction)[::-1]
    fast = transform.apply(reduced).astype(np.float32)
    plain = ResizeCrop.fit(1600, 900, out_hw[1], out_hw[0]).apply(read_rgb(path)).astype(np.float32)
    assert fast.shape == plain.shape == (*out_hw, 3)
    difference = np.abs(fast - plain)
    # of 255: the same picture (DCT vs area downscaling); one row of shift would give ~1.5 / 5
    assert difference.mean() < 0.5
    assert np.percentile(difference, 99) <= 2


def test_geometry_does_not_depend_on_the_decode_reduction() -> None:
    transform = ResizeCrop.fit(1600, 900, 704, 224)
    k = torch.tensor([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]])
    fitted_on_the_image = ResizeCrop(**{**transform.__dict__, "width_in": 0, "height_in": 0})
    assert torch.equal(transform.intrinsics(k), fitted_on_the_image.intrinsics(k))
    assert fitted_on_the_image.decode_reduction == 1  # stored size unknown: decode whole


def test_a_reduced_read_still_checks_the_recorded_size(tmp_path) -> None:
    path = tmp_path / "cam.jpg"
    _photo(path, 1600, 900)

    class Cam:
        width_px, height_px = 1600, 900

    assert read_camera_image(path, Cam, "the tables say 1600x900", 2).shape == (450, 800, 3)
    Cam.width_px, Cam.height_px = 1920, 1080
    with pytest.raises(
        ValueError, match=r"image is about 1600x900 \(800x450 at 1/2\) but the tables"
    ):
        read_camera_image(path, Cam, "the tables say 1920x1080", 2)
    with pytest.raises(ValueError, match="reduction must be 1, 2, 4 or 8"):
        read_rgb(path, 3)


def test_an_upscaled_input_decodes_whole() -> None:
    assert ResizeCrop.fit(160, 90, 704, 224).decode_reduction == 1
