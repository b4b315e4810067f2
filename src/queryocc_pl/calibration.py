"""Rotations and poses as the datasets store them, validated, not repaired (NumPy only).

nuScenes ``calibrated_sensor`` / ``ego_pose`` records, AV2 feathers and nuPlan databases store
rotations as ``(w, x, y, z)`` quaternions (or matrices). A quaternion with a corrupted component
would be normalised into a wrong but plausible rotation, so a norm that is not 1 to
:data:`UNIT_ROTATION_TOLERANCE` is refused, naming the record. No torch: the torch-free ONNX
runtime (:mod:`queryocc_pl.deploy.runtime`) reads its rigs with the same checks as the datasets.
:mod:`queryocc_pl.geometry.se3` re-exports the checks beside the torch transforms.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
from jaxtyping import Float64
from numpy.typing import ArrayLike
from pyquaternion import Quaternion

from queryocc_pl.errors import QueryOccInputError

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
        QueryOccInputError: (a ``ValueError``) naming ``what``: not ``(..., 4)``, a non-finite
            value, or a norm that differs from 1 by more than the tolerance.
    """
    quat = np.asarray(quat_wxyz, dtype=np.float64)
    if quat.ndim not in (1, 2) or quat.shape[-1] != 4:
        raise QueryOccInputError(
            f"{what}: expected a (w, x, y, z) rotation quaternion, got {quat.shape}"
        )
    table = quat.reshape(-1, 4)
    norm = np.linalg.norm(table, axis=1)
    finite = np.isfinite(table).all(axis=1)
    bad = ~finite | (np.abs(norm - 1.0) > UNIT_ROTATION_TOLERANCE)
    if bad.any():
        rows = np.flatnonzero(bad)
        limit = f"norm 1 +- {UNIT_ROTATION_TOLERANCE:g}; refused, not normalised"
        if quat.ndim == 1:
            raise QueryOccInputError(
                f"{what}: rotation quaternion (w, x, y, z) {quat.tolist()} has norm "
                f"{norm[0]:.6g}, expected a unit quaternion ({limit})"
            )
        labels = (np.asarray(names)[rows] if names is not None else rows)[:_NAMED].tolist()
        raise QueryOccInputError(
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
        QueryOccInputError: (a ``ValueError``) naming ``what``, the largest deviation from
            orthonormality and the determinant.
    """
    matrix = np.asarray(rotation, dtype=np.float64)
    if matrix.ndim < 2 or matrix.shape[-2:] != (3, 3):
        raise QueryOccInputError(f"{what}: expected a (3, 3) rotation matrix, got {matrix.shape}")
    if not np.isfinite(matrix).all():
        raise QueryOccInputError(f"{what}: non-finite rotation matrix {matrix.tolist()}")
    gram = np.swapaxes(matrix, -1, -2) @ matrix
    deviation = float(np.abs(gram - np.eye(3)).max())
    det = np.linalg.det(matrix)
    if deviation > UNIT_ROTATION_TOLERANCE or (det <= 0).any():
        raise QueryOccInputError(
            f"{what}: not a rotation matrix (max |R^T R - I| = {deviation:.3g}, tolerance "
            f"{UNIT_ROTATION_TOLERANCE:g}; det {np.round(det, 6).tolist()}): {matrix.tolist()}"
        )
    return matrix


def se3_from_translation_quaternion(translation: Any, rotation_wxyz: Any, what: str) -> np.ndarray:
    """``(4, 4)`` float64 from a translation ``(3,)`` and a unit quaternion ``(w, x, y, z)``, as
    nuScenes' ``calibrated_sensor`` and ``ego_pose`` records store them.

    Raises:
        QueryOccInputError: (a ``ValueError``) naming ``what``: wrong shapes, non-finite values,
            or a quaternion that is not unit-norm (:func:`unit_quaternion_wxyz`: refused, not
            normalised).
    """
    translation = np.asarray(translation, dtype=np.float64)
    rotation = np.asarray(rotation_wxyz, dtype=np.float64)
    if translation.shape != (3,) or rotation.shape != (4,):
        raise QueryOccInputError(
            f"{what}: expected translation (3,) and rotation (4,), got {translation.shape}, {rotation.shape}"
        )
    if not (np.isfinite(translation).all() and np.isfinite(rotation).all()):
        raise QueryOccInputError(
            f"{what}: non-finite pose or calibration {translation.tolist()}, {rotation.tolist()}"
        )
    out = np.eye(4)
    out[:3, :3] = Quaternion(unit_quaternion_wxyz(rotation, what)).rotation_matrix
    out[:3, 3] = translation
    return out
