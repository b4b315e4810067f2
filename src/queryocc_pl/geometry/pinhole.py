"""Pinhole camera model: projection, back-projection and image resize/crop of intrinsics.

Camera frame convention (OpenCV / nuScenes / av2): x right, y down, z forward (optical axis).
``intrinsics`` is the 3x3 matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels; pixel
``(u, v)`` = (column, row), with the centre of the top-left pixel at (0.5, 0.5).
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor


def project(
    points_cam: Float[Tensor, "*batch p 3"],
    intrinsics: Float[Tensor, "*batch 3 3"],
    eps_m: float = 1e-6,
) -> tuple[Float[Tensor, "*batch p 2"], Float[Tensor, "*batch p"]]:
    """Project camera-frame points to pixels.

    Returns:
        ``uv_px`` and ``depth_m`` (the z coordinate). Points with ``depth_m <= eps_m`` get
        meaningless pixels; callers mask them with ``depth_m > 0``.
    """
    depth_m = points_cam[..., 2]
    homogeneous = points_cam @ intrinsics.transpose(-1, -2)
    uv_px = homogeneous[..., :2] / depth_m.clamp_min(eps_m).unsqueeze(-1)
    return uv_px, depth_m


def unproject(
    uv_px: Float[Tensor, "*batch p 2"],
    depth_m: Float[Tensor, "*batch p"],
    intrinsics: Float[Tensor, "*batch 3 3"],
) -> Float[Tensor, "*batch p 3"]:
    """Lift pixels with metric z-depth to camera-frame points (inverse of :func:`project`)."""
    fx = intrinsics[..., 0, 0].unsqueeze(-1)
    fy = intrinsics[..., 1, 1].unsqueeze(-1)
    cx = intrinsics[..., 0, 2].unsqueeze(-1)
    cy = intrinsics[..., 1, 2].unsqueeze(-1)
    skew = intrinsics[..., 0, 1].unsqueeze(-1)
    y_cam = (uv_px[..., 1] - cy) / fy
    x_cam = (uv_px[..., 0] - cx - skew * y_cam) / fx
    return torch.stack([x_cam * depth_m, y_cam * depth_m, depth_m], dim=-1)


def in_image(uv_px: Float[Tensor, "*batch p 2"], width_px: int, height_px: int) -> Tensor:
    """Boolean mask of pixels inside a ``width_px`` x ``height_px`` image."""
    u, v = uv_px[..., 0], uv_px[..., 1]
    return (u >= 0) & (u < width_px) & (v >= 0) & (v < height_px)


def scale_crop_intrinsics(
    intrinsics: Float[Tensor, "*batch 3 3"],
    scale_x: float,
    scale_y: float,
    crop_left_px: float = 0.0,
    crop_top_px: float = 0.0,
) -> Float[Tensor, "*batch 3 3"]:
    """Intrinsics after resizing an image by ``(scale_x, scale_y)`` and then cropping.

    The crop removes ``crop_left_px`` columns and ``crop_top_px`` rows of the *resized* image.
    """
    out = intrinsics.clone()
    out[..., 0, :] = out[..., 0, :] * scale_x
    out[..., 1, :] = out[..., 1, :] * scale_y
    out[..., 0, 2] = out[..., 0, 2] - crop_left_px
    out[..., 1, 2] = out[..., 1, 2] - crop_top_px
    return out
