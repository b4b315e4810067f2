"""Analytic primitives of the simtown world and their vectorised ray / point tests.

Every solid is one of three shapes standing in the town frame (z up), rotated about z only:

* ``BOX``: ``half_m`` = half extents along the shape's local x, y, z;
* ``CYLINDER``: vertical axis, ``half_m`` = (radius, radius, half height);
* ``ELLIPSOID``: ``half_m`` = the three radii.

A :class:`Primitives` table is a struct of arrays (one row per primitive), so a whole world at
one instant is a handful of numpy arrays. The ray functions take one primitive and a bundle of
rays (the renderer's culled fast path); :func:`intersect_all` is the plain reference over
(rays x primitives) that the tests compare it with.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

BOX: Final[int] = 0
CYLINDER: Final[int] = 1
ELLIPSOID: Final[int] = 2
KIND_NAMES: Final[tuple[str, ...]] = ("box", "cylinder", "ellipsoid")

# Texture kinds used by the shader (see shading.py); stored per primitive.
TEX_NOISE: Final[int] = 0
TEX_FOLIAGE: Final[int] = 1
TEX_FACADE: Final[int] = 2
TEX_STRIPES: Final[int] = 3
TEX_GLASS: Final[int] = 4

RAY_EPS_M: Final[float] = 1e-4  # hits closer than this to the ray origin are ignored

# The 12 edges of a box given by the corner order of :func:`bounding_corners`.
BOX_EDGES: Final[np.ndarray] = np.array(
    [[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]]
)


@dataclass(frozen=True)
class Primitives:
    """A table of ``n`` primitives in the town frame.

    Attributes:
        kind: (n,) int8, ``BOX``/``CYLINDER``/``ELLIPSOID``.
        centre_m: (n, 3) float64 shape centre.
        half_m: (n, 3) float64 half extents / radius / radii (see module docstring).
        yaw_rad: (n,) float64 rotation about z (shape x axis = heading).
        train_id: (n,) int16 trained class id 0..14 (``classes.TRAIN_CLASS_NAMES``).
        object_id: (n,) int32 index of the world object the primitive belongs to.
        albedo: (n, 3) float32 RGB reflectance in [0, 1].
        texture: (n,) int8 texture kind (``TEX_*``).
    """

    kind: np.ndarray
    centre_m: np.ndarray
    half_m: np.ndarray
    yaw_rad: np.ndarray
    train_id: np.ndarray
    object_id: np.ndarray
    albedo: np.ndarray
    texture: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.kind)
        for name, shape in (
            ("centre_m", (n, 3)),
            ("half_m", (n, 3)),
            ("yaw_rad", (n,)),
            ("train_id", (n,)),
            ("object_id", (n,)),
            ("albedo", (n, 3)),
            ("texture", (n,)),
        ):
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"Primitives.{name}: expected shape {shape}, got {getattr(self, name).shape}"
                )
        if n and (self.half_m <= 0).any():
            raise ValueError("Primitives.half_m: every half extent must be positive")

    def __len__(self) -> int:
        return len(self.kind)

    def subset(self, index: np.ndarray) -> Primitives:
        """The primitives at ``index`` (boolean mask or integer array)."""
        return Primitives(
            kind=self.kind[index],
            centre_m=self.centre_m[index],
            half_m=self.half_m[index],
            yaw_rad=self.yaw_rad[index],
            train_id=self.train_id[index],
            object_id=self.object_id[index],
            albedo=self.albedo[index],
            texture=self.texture[index],
        )

    @staticmethod
    def concatenate(parts: list[Primitives]) -> Primitives:
        """Stack several tables into one (row order kept)."""
        if not parts:
            return empty_primitives()
        return Primitives(
            **{
                name: np.concatenate([getattr(p, name) for p in parts])
                for name in (
                    "kind",
                    "centre_m",
                    "half_m",
                    "yaw_rad",
                    "train_id",
                    "object_id",
                    "albedo",
                    "texture",
                )
            }
        )


def empty_primitives() -> Primitives:
    """A table with no rows and the right dtypes."""
    return Primitives(
        kind=np.zeros(0, np.int8),
        centre_m=np.zeros((0, 3)),
        half_m=np.zeros((0, 3)),
        yaw_rad=np.zeros(0),
        train_id=np.zeros(0, np.int16),
        object_id=np.zeros(0, np.int32),
        albedo=np.zeros((0, 3), np.float32),
        texture=np.zeros(0, np.int8),
    )


def bounding_corners(prims: Primitives) -> np.ndarray:
    """(n, 8, 3) corners of each primitive's oriented bounding box in the town frame.

    Corner ``k`` has local signs ``(x, y, z) = (bit0, bit1, bit2)`` of ``k`` mapped to -1/+1.
    """
    signs = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], float) * 2 - 1
    local = signs[None] * prims.half_m[:, None, :]  # (n, 8, 3)
    cos, sin = np.cos(prims.yaw_rad)[:, None], np.sin(prims.yaw_rad)[:, None]
    x = cos * local[..., 0] - sin * local[..., 1]
    y = sin * local[..., 0] + cos * local[..., 1]
    return np.stack([x, y, local[..., 2]], -1) + prims.centre_m[:, None, :]


def to_local(
    points_town: np.ndarray, centre_m: np.ndarray, yaw_rad: float | np.ndarray
) -> np.ndarray:
    """Points (..., 3) in the town frame to a primitive's local frame (un-rotated about z)."""
    rel = points_town - centre_m
    cos, sin = np.cos(yaw_rad), np.sin(yaw_rad)
    x = cos * rel[..., 0] + sin * rel[..., 1]
    y = -sin * rel[..., 0] + cos * rel[..., 1]
    return np.stack([x, y, rel[..., 2]], -1)


def dirs_to_local(dirs_town: np.ndarray, yaw_rad: float | np.ndarray) -> np.ndarray:
    """Directions (..., 3) rotated into a primitive's local frame."""
    if np.ndim(yaw_rad) == 0:
        cos, sin = float(np.cos(yaw_rad)), float(np.sin(yaw_rad))
        rotation = np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]], dirs_town.dtype)
        return dirs_town @ rotation  # row vectors: d_local = R(-yaw) d = d @ R(yaw)
    cos, sin = np.cos(yaw_rad), np.sin(yaw_rad)
    x = cos * dirs_town[..., 0] + sin * dirs_town[..., 1]
    y = -sin * dirs_town[..., 0] + cos * dirs_town[..., 1]
    return np.stack([x, y, dirs_town[..., 2]], -1)


def _safe(values: np.ndarray) -> np.ndarray:
    """Replace near-zero direction components so that slab divisions stay finite."""
    tiny = np.float32(1e-12)
    return np.where(np.abs(values) < tiny, np.where(values < 0, -tiny, tiny), values)


def ray_distance_local(
    kind: int, half_m: np.ndarray, origin_local: np.ndarray, dirs_local: np.ndarray
) -> np.ndarray:
    """Ray parameter of the first entry into one primitive, in its local frame.

    Args:
        kind: ``BOX``, ``CYLINDER`` or ``ELLIPSOID``.
        half_m: (3,) half extents / radius / radii.
        origin_local: (..., 3) ray origins (broadcast against ``dirs_local``).
        dirs_local: (..., 3) ray directions (any length; the result is in their units).

    Returns:
        (...) float ``t`` with ``origin + t * dir`` on the surface, ``inf`` for a miss or for a
        ray starting inside the shape (sensors are never inside solids).
    """
    o = np.asarray(origin_local)
    # Per-axis scalar arithmetic: reductions over a length-3 last axis are slow in numpy.
    ox, oy, oz = o[..., 0], o[..., 1], o[..., 2]
    dx, dy, dz = dirs_local[..., 0], dirs_local[..., 1], dirs_local[..., 2]
    hx, hy, hz = half_m[0], half_m[1], half_m[2]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if kind == BOX:
            t_near = np.full(np.broadcast_shapes(ox.shape, dx.shape), -np.inf, dx.dtype)
            t_far = np.full_like(t_near, np.inf)
            for oa, da, ha in ((ox, dx, hx), (oy, dy, hy), (oz, dz, hz)):
                inv = 1.0 / _safe(da)
                t1 = (-ha - oa) * inv
                t2 = (ha - oa) * inv
                np.maximum(t_near, np.minimum(t1, t2), out=t_near)
                np.minimum(t_far, np.maximum(t1, t2), out=t_far)
            hit = (t_near <= t_far) & (t_near > RAY_EPS_M)
            return np.where(hit, t_near, np.inf)
        if kind == CYLINDER:
            radius, half_h = hx, hz
            a = dx * dx + dy * dy
            b = ox * dx + oy * dy
            c = ox * ox + oy * oy - radius * radius
            disc = b * b - a * c
            t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / np.where(a > 0, a, 1.0)
            z_side = oz + t_side * dz
            side_ok = (disc >= 0) & (a > 1e-18) & (t_side > RAY_EPS_M) & (np.abs(z_side) <= half_h)
            cap_z = np.where(dz < 0, half_h, -half_h)
            t_cap = (cap_z - oz) / _safe(dz)
            cx, cy = ox + t_cap * dx, oy + t_cap * dy
            cap_ok = (t_cap > RAY_EPS_M) & (cx * cx + cy * cy <= radius * radius)
            return np.minimum(np.where(side_ok, t_side, np.inf), np.where(cap_ok, t_cap, np.inf))
        if kind == ELLIPSOID:
            sx, sy, sz = ox / hx, oy / hy, oz / hz
            ex, ey, ez = dx / hx, dy / hy, dz / hz
            a = ex * ex + ey * ey + ez * ez
            b = sx * ex + sy * ey + sz * ez
            c = sx * sx + sy * sy + sz * sz - 1.0
            disc = b * b - a * c
            t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
            return np.where((disc >= 0) & (t > RAY_EPS_M) & (c > 0), t, np.inf)
    raise ValueError(f"unknown primitive kind {kind}; expected one of {KIND_NAMES}")


def ray_distance(
    prims: Primitives, index: int, origin_town: np.ndarray, dirs_town: np.ndarray
) -> np.ndarray:
    """:func:`ray_distance_local` for primitive ``index`` of ``prims`` with town-frame rays.

    ``origin_town`` is one (3,) origin shared by all rays; ``dirs_town`` is (r, 3).
    """
    yaw = float(prims.yaw_rad[index])
    origin_local = to_local(origin_town, prims.centre_m[index], yaw).astype(dirs_town.dtype)
    dirs_local = dirs_to_local(dirs_town, yaw)
    half = prims.half_m[index].astype(dirs_town.dtype)
    return ray_distance_local(int(prims.kind[index]), half, origin_local, dirs_local)


def intersect_all(
    prims: Primitives, origin_town: np.ndarray, dirs_town: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Plain reference: test every ray against every primitive, no culling.

    Args:
        origin_town: (3,) shared ray origin.
        dirs_town: (r, 3) directions.

    Returns:
        ``t`` (r,) of the nearest hit (inf if none) and the primitive index (r,) int (-1 if none).
    """
    best_t = np.full(len(dirs_town), np.inf, dtype=dirs_town.dtype)
    best_i = np.full(len(dirs_town), -1, dtype=np.int64)
    for i in range(len(prims)):
        t = ray_distance(prims, i, origin_town, dirs_town)
        closer = t < best_t
        best_t[closer] = t[closer]
        best_i[closer] = i
    return best_t, best_i


def contains_local(kind: int, half_m: np.ndarray, points_local: np.ndarray) -> np.ndarray:
    """(...) bool: points (..., 3) in a primitive's local frame that lie inside it."""
    p = points_local
    if kind == BOX:
        return (np.abs(p) <= half_m).all(-1)
    if kind == CYLINDER:
        radial = p[..., 0] ** 2 + p[..., 1] ** 2
        return (radial <= half_m[0] ** 2) & (np.abs(p[..., 2]) <= half_m[2])
    if kind == ELLIPSOID:
        return ((p / half_m) ** 2).sum(-1) <= 1.0
    raise ValueError(f"unknown primitive kind {kind}; expected one of {KIND_NAMES}")


def normals_at(prims: Primitives, index: np.ndarray, points_town: np.ndarray) -> np.ndarray:
    """(r, 3) outward unit normals at surface points of the primitives ``index`` (r,).

    Boxes take the face whose normalised coordinate is largest; cylinders the cap when the point
    is closer (relative to size) to a cap than to the side; ellipsoids the gradient.
    """
    kind = prims.kind[index]
    half = prims.half_m[index]
    yaw = prims.yaw_rad[index]
    local = to_local(points_town, prims.centre_m[index], yaw)
    normal = np.zeros_like(local)
    box = kind == BOX
    if box.any():
        rel = np.abs(local[box]) / half[box]
        axis = rel.argmax(-1)
        n = np.zeros_like(rel)
        n[np.arange(len(axis)), axis] = np.sign(local[box][np.arange(len(axis)), axis])
        normal[box] = n
    cyl = kind == CYLINDER
    if cyl.any():
        p, h = local[cyl], half[cyl]
        radial = np.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2)
        on_cap = np.abs(p[:, 2]) / h[:, 2] > radial / h[:, 0]
        n = np.zeros_like(p)
        n[:, 0] = np.where(on_cap, 0.0, p[:, 0] / np.maximum(radial, 1e-9))
        n[:, 1] = np.where(on_cap, 0.0, p[:, 1] / np.maximum(radial, 1e-9))
        n[:, 2] = np.where(on_cap, np.sign(p[:, 2]), 0.0)
        normal[cyl] = n
    ell = kind == ELLIPSOID
    if ell.any():
        normal[ell] = local[ell] / half[ell] ** 2
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    cos, sin = np.cos(yaw), np.sin(yaw)
    x = cos * normal[:, 0] - sin * normal[:, 1]
    y = sin * normal[:, 0] + cos * normal[:, 1]
    return np.stack([x, y, normal[:, 2]], -1)
