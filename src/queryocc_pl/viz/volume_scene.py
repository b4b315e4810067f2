"""Occupancy volumes as cube meshes: one triangle mesh per class, interior faces culled.

A voxel is drawn as the faces of its cube that can be seen: a face is kept only where the
neighbouring voxel across it is not of the same class (``cull="class"``) or is free
(``cull="solid"``). Faces on the border of the grid face free space and are kept. Quads are split
into two triangles wound counter-clockwise seen from outside (the right-hand normal points out
of the voxel), and the corners of one mesh are shared, so a surface of ``f`` quads has about
``f`` vertices instead of ``4 f``.

Two forms: :func:`class_quads` gives the visible faces compactly (voxel index, direction), which
is what the viewer page ships, its script building the mesh in the browser; :func:`quads_mesh`
is the plain reference mesher in numpy (the browser tests compare the two triangle for
triangle), and :func:`class_meshes` both in one.

Why per class (the default): the viewer hides and shows classes one by one (the legend), and a
class mesh culled against *any* occupied neighbour would show holes wherever it touched a hidden
class. ``"solid"`` culls the faces between two classes as well (fewer triangles, one opaque
volume); docs/commands.md ("The 3D viewer") gives both counts for a dense grid.

Frames and units: vertices are in the grid's frame (the ego frame for Occ3D), metres; labels are
Occ3D ids indexed ``[x, y, z]`` with 17 = free.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
from jaxtyping import Bool, Float32, Int32, Int64, Integer, UInt8

from queryocc_pl.classes import NUM_OCC3D_CLASSES, OCC3D_FREE_ID
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID, VoxelGrid

CullMode = Literal["class", "solid"]
#: the six face directions as (axis, sign)
FACE_DIRECTIONS: Final[tuple[tuple[int, int], ...]] = tuple(
    (axis, sign) for axis in range(3) for sign in (1, -1)
)


@dataclass(frozen=True)
class VoxelMesh:
    """A triangle mesh of voxel faces.

    Attributes:
        vertices_m: ``(v, 3)`` float32 corner positions, metres, in the grid's frame.
        triangles: ``(t, 3)`` int32 vertex indices, counter-clockwise seen from outside.
        num_voxels: voxels the mesh was made from.
    """

    vertices_m: Float32[np.ndarray, "v 3"]
    triangles: Int32[np.ndarray, "tri 3"]
    num_voxels: int

    @property
    def num_triangles(self) -> int:
        return int(self.triangles.shape[0])

    @staticmethod
    def empty() -> VoxelMesh:
        return VoxelMesh(
            np.zeros((0, 3), dtype=np.float32), np.zeros((0, 3), dtype=np.int32), num_voxels=0
        )


def masked_labels(
    labels: Integer[np.ndarray, "x y z"], mask: Bool[np.ndarray, "x y z"] | None
) -> UInt8[np.ndarray, "x y z"]:
    """``labels`` as uint8 with every voxel outside ``mask`` set to free (17)."""
    labels = np.asarray(labels)
    if labels.size and (labels.min() < 0 or labels.max() > OCC3D_FREE_ID):
        raise ValueError(
            f"masked_labels: labels must be Occ3D ids 0..{OCC3D_FREE_ID}, got values in "
            f"[{labels.min()}, {labels.max()}]"
        )
    out = labels.astype(np.uint8, copy=True)
    if mask is not None:
        if mask.shape != labels.shape:
            raise ValueError(
                f"masked_labels: mask shape {mask.shape} != labels shape {labels.shape}"
            )
        out[~mask.astype(bool)] = OCC3D_FREE_ID
    return out


def exposed_faces(
    labels: UInt8[np.ndarray, "x y z"], axis: int, sign: int, cull: CullMode = "class"
) -> Bool[np.ndarray, "x y z"]:
    """Where a non-free voxel shows its face towards ``sign * e_axis``.

    The neighbour beyond the grid's border counts as free, so border faces are always kept.
    """
    if axis not in (0, 1, 2) or sign not in (1, -1):
        raise ValueError(f"exposed_faces: axis must be 0..2 and sign +-1, got {axis}, {sign}")
    pad = [(1, 1) if a == axis else (0, 0) for a in range(3)]
    padded = np.pad(labels, pad, constant_values=OCC3D_FREE_ID)
    n = labels.shape[axis]
    neighbour = np.take(padded, np.arange(n) + 1 + sign, axis=axis)
    occupied = labels != OCC3D_FREE_ID
    if cull == "class":
        return occupied & (neighbour != labels)
    if cull == "solid":
        return occupied & (neighbour == OCC3D_FREE_ID)
    raise ValueError(f"exposed_faces: cull must be 'class' or 'solid', got {cull!r}")


@dataclass(frozen=True)
class VoxelQuads:
    """The visible faces of some voxels, compactly: what the page ships to the browser.

    Attributes:
        cells: ``(f,)`` flat voxel index of each face's voxel, ``(ix * ny + iy) * nz + iz``.
        directions: ``(f,)`` index of the face's direction in :data:`FACE_DIRECTIONS`.
        num_voxels: voxels the faces belong to.
    """

    cells: Int64[np.ndarray, " f"]
    directions: UInt8[np.ndarray, " f"]
    num_voxels: int

    @property
    def num_faces(self) -> int:
        return int(self.cells.shape[0])

    @staticmethod
    def empty() -> VoxelQuads:
        return VoxelQuads(np.zeros(0, np.int64), np.zeros(0, np.uint8), num_voxels=0)


def class_quads(
    labels: Integer[np.ndarray, "x y z"],
    mask: Bool[np.ndarray, "x y z"] | None = None,
    grid: VoxelGrid = OCC3D_GRID,
    cull: CullMode = "class",
) -> dict[int, VoxelQuads]:
    """The visible faces of each Occ3D class present in ``labels`` (inside ``mask``).

    Args:
        labels: Occ3D ids indexed ``[x, y, z]`` on ``grid``, 17 = free.
        mask: voxels to draw (e.g. ``mask_camera``); the rest count as free.
        grid: the labels' voxel grid (its shape must be the labels' shape).
        cull: ``"class"`` keeps faces between two classes (a closed surface per class),
            ``"solid"`` keeps only faces towards free space.

    Returns:
        class id -> faces, for every class with at least one voxel, in increasing id order;
        within a class the faces are ordered by direction, then by cell.
    """
    shown = masked_labels(labels, mask)
    if shown.shape != tuple(grid.shape):
        raise ValueError(f"class_quads: labels shape {shown.shape} != grid shape {grid.shape}")
    flat = shown.reshape(-1)
    cells: dict[int, list[np.ndarray]] = {}
    directions: dict[int, list[np.ndarray]] = {}
    for d, (axis, sign) in enumerate(FACE_DIRECTIONS):
        index = np.flatnonzero(exposed_faces(shown, axis, sign, cull))  # C order = flat index
        classes = flat[index]
        for c in np.unique(classes):
            chosen = index[classes == c]
            cells.setdefault(int(c), []).append(chosen)
            directions.setdefault(int(c), []).append(np.full(chosen.shape, d, np.uint8))
    counts = np.bincount(flat, minlength=NUM_OCC3D_CLASSES)
    return {
        c: VoxelQuads(
            np.concatenate(cells[c]).astype(np.int64),
            np.concatenate(directions[c]),
            int(counts[c]),
        )
        for c in sorted(cells)
    }


def face_corners(
    voxel_index: Integer[np.ndarray, "f 3"], axis: int, sign: int
) -> Integer[np.ndarray, "f 4 3"]:
    """Lattice corners of each voxel's face towards ``sign * e_axis``, counter-clockwise seen
    from outside: ``u x v = sign * e_axis`` with u, v the next two axes (swapped for ``-``).

    The page's script builds its meshes with this same rule (``meshFromQuads``)."""
    u = np.eye(3, dtype=np.int64)[(axis + 1) % 3]
    v = np.eye(3, dtype=np.int64)[(axis + 2) % 3]
    if sign < 0:
        u, v = v, u
    base = voxel_index.astype(np.int64)
    if sign > 0:
        base = base + np.eye(3, dtype=np.int64)[axis]
    offsets = np.stack([np.zeros(3, np.int64), u, u + v, v])  # (4, 3)
    return base[:, None, :] + offsets[None, :, :]


def quads_mesh(quads: VoxelQuads, grid: VoxelGrid = OCC3D_GRID) -> VoxelMesh:
    """Faces -> a triangle mesh with shared vertices, in metres (two triangles per face,
    ``(0, 1, 2)`` and ``(0, 2, 3)`` of its corners)."""
    if quads.num_faces == 0:
        return VoxelMesh.empty()
    corners = np.zeros((quads.num_faces, 4, 3), dtype=np.int64)
    voxel_index = np.stack(np.unravel_index(quads.cells, grid.shape), axis=1)
    for d, (axis, sign) in enumerate(FACE_DIRECTIONS):
        chosen = quads.directions == d
        corners[chosen] = face_corners(voxel_index[chosen], axis, sign)
    _, ny, nz = (n + 1 for n in grid.shape)
    flat = corners.reshape(-1, 3)
    keys = (flat[:, 0] * ny + flat[:, 1]) * nz + flat[:, 2]
    unique_keys, inverse = np.unique(keys, return_inverse=True)
    lattice = np.stack(
        [unique_keys // (ny * nz), (unique_keys // nz) % ny, unique_keys % nz], axis=1
    )
    lower = np.asarray(grid.lower_m, dtype=np.float64)
    vertices_m = (lower + lattice * grid.voxel_size_m).astype(np.float32)
    faces = inverse.reshape(-1, 4).astype(np.int32)
    triangles = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]], axis=0)
    return VoxelMesh(vertices_m, np.ascontiguousarray(triangles), quads.num_voxels)


def class_meshes(
    labels: Integer[np.ndarray, "x y z"],
    mask: Bool[np.ndarray, "x y z"] | None = None,
    grid: VoxelGrid = OCC3D_GRID,
    cull: CullMode = "class",
) -> dict[int, VoxelMesh]:
    """:func:`class_quads` as triangle meshes (:func:`quads_mesh`), class id -> mesh."""
    return {c: quads_mesh(q, grid) for c, q in class_quads(labels, mask, grid, cull).items()}


def mesh_totals(meshes: dict[int, VoxelMesh]) -> tuple[int, int, int]:
    """(voxels, vertices, triangles) summed over ``meshes``."""
    return (
        sum(m.num_voxels for m in meshes.values()),
        sum(int(m.vertices_m.shape[0]) for m in meshes.values()),
        sum(m.num_triangles for m in meshes.values()),
    )
