"""Rigid transforms as batched 4x4 homogeneous matrices.

Naming follows av2: ``dst_SE3_src`` maps points from frame ``src`` to frame ``dst`` and
transforms compose right to left, ``ego_SE3_cam = ego_SE3_lidar @ lidar_SE3_cam``.
All torch functions broadcast over leading dimensions and are differentiable.

Rotations read from data (nuScenes records, AV2 feathers, nuPlan databases) are validated, not
repaired, by the NumPy checks :func:`unit_quaternion_wxyz` and :func:`check_rotation_matrix`: a
quaternion with a corrupted component would otherwise be normalised into a wrong but plausible
rotation.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import torch
from jaxtyping import Float, Float64
from numpy.typing import ArrayLike
from torch import Tensor

#: Largest accepted ``| |q| - 1 |`` of a stored rotation quaternion, and largest accepted entry
#: of ``|R^T R - I|`` of a rotation matrix read from data. Measured: at most 2.2e-16 (float64
#: rounding) over every stored quaternion of the tests' real data (nuScenes v1.0-mini excerpt:
#: 14 calibrated_sensor / ego_pose records; AV2 sensor log: 2,717 feather rows), of the
#: simulator's nuScenes, AV2 and nuPlan exports and of the nuPlan test database. A quaternion
#: stored as float32 is unit to ~1e-7, one printed with 5 decimals to ~1e-5. Zeroing a component
#: of magnitude c moves the norm by about c^2 / 2, so any component above 0.015 that is lost is
#: refused (one of (0.5, -0.5, 0.5, -0.5): norm 0.866).
UNIT_ROTATION_TOLERANCE: Final[float] = 1e-4
_NAMED: Final[int] = 5  # bad rows named in an error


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


def unit_quaternion_wxyz(
    quat_wxyz: ArrayLike, what: str, names: ArrayLike | None = None
) -> Float64[np.ndarray, "*batch 4"]:
    """A stored ``(w, x, y, z)`` rotation quaternion (or a table of them), validated, then
    normalised (it is unit to :data:`UNIT_ROTATION_TOLERANCE`, so normalising only removes
    rounding).

    Args:
        quat_wxyz: ``(4,)`` or ``(n, 4)`` quaternions, as read.
        what: the record(s) and file, for errors (e.g. ``sample <token> ... (calibrated_sensor
            <token> in <file>)``, ``nuPlan <db> table 'camera', column 'rotation', token <hex>``).
        names: for a table, one name per row (timestamp, sensor name); errors list the first
            bad ones (row numbers without it).

    Returns:
        float64 unit quaternions of the input's shape.

    Raises:
        ValueError: naming ``what``: not ``(..., 4)``, a non-finite value, or a norm that differs
            from 1 by more than the tolerance.
    """
    quat = np.asarray(quat_wxyz, dtype=np.float64)
    if quat.ndim not in (1, 2) or quat.shape[-1] != 4:
        raise ValueError(f"{what}: expected a (w, x, y, z) rotation quaternion, got {quat.shape}")
    table = quat.reshape(-1, 4)
    norm = np.linalg.norm(table, axis=1)
    finite = np.isfinite(table).all(axis=1)
    bad = ~finite | (np.abs(norm - 1.0) > UNIT_ROTATION_TOLERANCE)
    if bad.any():
        rows = np.flatnonzero(bad)
        limit = f"norm 1 +- {UNIT_ROTATION_TOLERANCE:g}; refused, not normalised"
        if quat.ndim == 1:
            raise ValueError(
                f"{what}: rotation quaternion (w, x, y, z) {quat.tolist()} has norm "
                f"{norm[0]:.6g}, expected a unit quaternion ({limit})"
            )
        labels = (np.asarray(names)[rows] if names is not None else rows)[:_NAMED].tolist()
        raise ValueError(
            f"{what}: {len(rows)} rotation quaternion(s) are not unit ({limit}): "
            f"{labels} have norm(s) {np.round(norm[rows[:_NAMED]], 6).tolist()}"
        )
    return (table / norm[:, None]).reshape(quat.shape)


def check_rotation_matrix(rotation: ArrayLike, what: str) -> Float64[np.ndarray, "*batch 3 3"]:
    """A rotation matrix read from data, validated: finite, orthonormal (``|R^T R - I|`` within
    :data:`UNIT_ROTATION_TOLERANCE`) and proper (``det R > 0``, not a reflection).

    Args:
        rotation: ``(..., 3, 3)``.
        what: the record and file, for errors.

    Returns:
        The matrices as float64, unchanged.

    Raises:
        ValueError: naming ``what``, the largest deviation from orthonormality and the
            determinant.
    """
    matrix = np.asarray(rotation, dtype=np.float64)
    if matrix.ndim < 2 or matrix.shape[-2:] != (3, 3):
        raise ValueError(f"{what}: expected a (3, 3) rotation matrix, got {matrix.shape}")
    if not np.isfinite(matrix).all():
        raise ValueError(f"{what}: non-finite rotation matrix {matrix.tolist()}")
    gram = np.swapaxes(matrix, -1, -2) @ matrix
    deviation = float(np.abs(gram - np.eye(3)).max())
    det = np.linalg.det(matrix)
    if deviation > UNIT_ROTATION_TOLERANCE or (det <= 0).any():
        raise ValueError(
            f"{what}: not a rotation matrix (max |R^T R - I| = {deviation:.3g}, tolerance "
            f"{UNIT_ROTATION_TOLERANCE:g}; det {np.round(det, 6).tolist()}): {matrix.tolist()}"
        )
    return matrix
