"""Rigid transforms as batched 4x4 homogeneous matrices.

Naming follows av2: ``dst_SE3_src`` maps points from frame ``src`` to frame ``dst`` and
transforms compose right to left, ``ego_SE3_cam = ego_SE3_lidar @ lidar_SE3_cam``.
All torch functions broadcast over leading dimensions and are differentiable.

Rotations read from data (nuScenes records, AV2 feathers, nuPlan databases) are validated, not
repaired, by the NumPy checks of :mod:`queryocc_pl.calibration` (re-exported here): a quaternion
with a corrupted component would otherwise be normalised into a wrong but plausible rotation.
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor

from queryocc_pl.calibration import (
    UNIT_ROTATION_TOLERANCE,
    check_rotation_matrix,
    unit_quaternion_wxyz,
)

__all__ = [
    "UNIT_ROTATION_TOLERANCE",
    "check_rotation_matrix",
    "rotation_from_quaternion_wxyz",
    "se3_apply",
    "se3_compose",
    "se3_from_rotation_translation",
    "se3_inverse",
    "se3_translation",
    "unit_quaternion_wxyz",
]


def se3_from_rotation_translation(
    rotation: Float[Tensor, "*#batch 3 3"], translation_m: Float[Tensor, "*#batch 3"]
) -> Float[Tensor, "*#batch 4 4"]:
    """Build ``dst_SE3_src`` from a rotation matrix and a translation (metres)."""
    batch = rotation.shape[:-2]
    out = torch.zeros(*batch, 4, 4, dtype=rotation.dtype, device=rotation.device)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation_m
    out[..., 3, 3] = 1.0
    return out


def rotation_from_quaternion_wxyz(
    quat_wxyz: Float[Tensor, "*batch 4"],
) -> Float[Tensor, "*batch 3 3"]:
    """Rotation matrix from a (w, x, y, z) quaternion, as nuScenes, nuPlan and av2 store them.

    The quaternion is normalised first (any non-zero quaternion gives a rotation); a quaternion
    read from data is checked with :func:`unit_quaternion_wxyz` before it gets here.
    """
    q = quat_wxyz / quat_wxyz.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def se3_inverse(dst_SE3_src: Float[Tensor, "*batch 4 4"]) -> Float[Tensor, "*batch 4 4"]:
    """``src_SE3_dst`` from ``dst_SE3_src``, using R^T rather than a general matrix inverse."""
    rotation = dst_SE3_src[..., :3, :3]
    translation = dst_SE3_src[..., :3, 3]
    rotation_t = rotation.transpose(-1, -2)
    return se3_from_rotation_translation(
        rotation_t, -(rotation_t @ translation.unsqueeze(-1)).squeeze(-1)
    )


def se3_compose(
    a_SE3_b: Float[Tensor, "*#batch 4 4"], b_SE3_c: Float[Tensor, "*#batch 4 4"]
) -> Float[Tensor, "*#batch 4 4"]:
    """``a_SE3_c = a_SE3_b @ b_SE3_c``."""
    return a_SE3_b @ b_SE3_c


def se3_apply(
    dst_SE3_src: Float[Tensor, "*#batch 4 4"], points_src: Float[Tensor, "*#batch p 3"]
) -> Float[Tensor, "*#batch p 3"]:
    """Map points (metres) from ``src`` to ``dst``."""
    rotation = dst_SE3_src[..., :3, :3]
    translation = dst_SE3_src[..., :3, 3]
    return points_src @ rotation.transpose(-1, -2) + translation.unsqueeze(-2)


def se3_translation(dst_SE3_src: Float[Tensor, "*batch 4 4"]) -> Float[Tensor, "*batch 3"]:
    """Position of the ``src`` origin in ``dst`` (e.g. a sensor's origin in the ego frame)."""
    return dst_SE3_src[..., :3, 3]
