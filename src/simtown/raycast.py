"""Ray casting of posed primitives, z-buffer style: the first hit of every ray of a ray image.

Fast path (see :func:`cast`): every primitive's bounding box is mapped to a conservative
rectangle of the sensor's ray image (:func:`simtown.camera_render.pinhole_rects` for a camera,
:func:`simtown.lidar_render.spherical_rects` for the lidar), and only the rays inside that
rectangle are tested against it. :func:`simtown.primitives.intersect_all` is the uncullled
reference it is tested against. The ground plane z = 0 is intersected analytically.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from simtown.primitives import Primitives, ray_distance
from simtown.world import GroundMap

GROUND_INDEX: Final[int] = -2  # prim index of a ground hit; -1 = no hit (sky)
UNKNOWN_ID: Final[int] = 255  # trained class of a pixel without a hit (sky)


@dataclass(frozen=True)
class CastResult:
    """First hits of a ray image of shape (h, w).

    Attributes:
        t: (h, w) float32 ray parameter of the hit (z-depth for cameras, range for lidar),
            inf where nothing is hit.
        prim_index: (h, w) int64 index into the primitives, ``GROUND_INDEX`` for the ground,
            -1 for no hit.
        silhouette_px: (n_objects,) int64 rays hitting each object when nothing else occludes
            it (for nuScenes visibility levels).
    """

    t: np.ndarray
    prim_index: np.ndarray
    silhouette_px: np.ndarray


def cast(
    prims: Primitives,
    n_objects: int,
    origin_town: np.ndarray,
    dirs_town: np.ndarray,
    rects: list[tuple[int, int, int, int, int]],
    near_t: np.ndarray,
    ground: GroundMap | None,
    max_t: float,
    count_objects: np.ndarray | None = None,
) -> CastResult:
    """Nearest hit per ray over the primitives listed in ``rects`` (and the ground plane).

    Args:
        prims: the posed primitives.
        n_objects: number of world objects (length of the silhouette counter).
        origin_town: (3,) shared ray origin.
        dirs_town: (h, w, 3) float32 ray directions.
        rects: ``(prim, row0, row1, col0, col1)`` candidate rectangles.
        near_t: (n_prims,) lower bound of each primitive's hit parameter ``t``.
        ground: the ground map, or None for no ground plane.
        max_t: hits at or beyond this are dropped.
        count_objects: (n_objects,) bool, objects whose unoccluded silhouette is counted
            (None: none). Their primitives are never skipped by the occlusion test.

    The rectangles are visited object by object, nearest object first. The ground goes in
    first, so a primitive whose rectangle is already covered by hits nearer than ``near_t``
    cannot change anything and is skipped (occlusion culling), unless it is counted.
    """
    h, w = dirs_town.shape[:2]
    t_buf = np.full((h, w), np.inf, np.float32)
    index = np.full((h, w), -1, np.int64)
    if ground is not None:
        dz = dirs_town[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(dz < -1e-9, -origin_town[2] / dz, np.inf).astype(np.float32)
        on_ground = t_ground < max_t
        t_buf[on_ground] = t_ground[on_ground]
        index[on_ground] = GROUND_INDEX
    last_object = np.full((h, w), -1, np.int64)
    silhouette = np.zeros(n_objects, np.int64)
    counted = np.zeros(n_objects, bool) if count_objects is None else count_objects
    if rects:
        prim_of_rect = np.array([r[0] for r in rects])
        obj_of_rect = prims.object_id[prim_of_rect]
        object_near = np.full(n_objects, np.inf)
        np.minimum.at(object_near, obj_of_rect, near_t[prim_of_rect])
        order = np.lexsort((prim_of_rect, obj_of_rect, object_near[obj_of_rect]))
    else:
        order = np.zeros(0, np.int64)
    for k in order:
        p, r0, r1, c0, c1 = rects[k]
        oid = int(prims.object_id[p])
        t_view = t_buf[r0:r1, c0:c1]
        if not counted[oid] and t_view.max() < near_t[p]:
            continue
        block = dirs_town[r0:r1, c0:c1]
        t = ray_distance(prims, p, origin_town, block.reshape(-1, 3)).reshape(block.shape[:2])
        hit = t < max_t
        if not hit.any():
            continue
        if counted[oid]:
            seen = last_object[r0:r1, c0:c1]
            silhouette[oid] += int((hit & (seen != oid)).sum())
            seen[hit] = oid
        closer = t < t_view
        t_view[closer] = t[closer]
        index[r0:r1, c0:c1][closer] = p
    t_buf[t_buf >= max_t] = np.inf
    index[~np.isfinite(t_buf)] = -1
    return CastResult(t_buf, index, silhouette)
