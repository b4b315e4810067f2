"""Shading of ray hits: textured albedo and surface normals of the ground and the primitives.

Textures are procedural (hashed lattice noise, stripes, facade windows, glass bands), a
function of the hit point alone, so a surface looks the same from every camera and frame.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from simtown.primitives import (
    TEX_FACADE,
    TEX_FOLIAGE,
    TEX_GLASS,
    TEX_STRIPES,
    Primitives,
    normals_at,
)
from simtown.raycast import GROUND_INDEX
from simtown.world import GROUND_ALBEDO, GROUND_MARKING, GroundMap

SUN_DIRECTION: Final[np.ndarray] = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])
AMBIENT: Final[float] = 0.35


def _hash01(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, salt: int = 0) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer lattice cell."""
    h = (
        (ix.astype(np.int64) * 73856093)
        ^ (iy.astype(np.int64) * 19349663)
        ^ (iz.astype(np.int64) * 83492791)
    )
    h = (h ^ salt) & 0xFFFFFFFF
    h = ((h >> 16) ^ h) * 0x45D9F3B & 0xFFFFFFFF
    h = ((h >> 16) ^ h) * 0x45D9F3B & 0xFFFFFFFF
    h = (h >> 16) ^ h
    return (h & 0xFFFF).astype(np.float32) / 65536.0


def _noise(points: np.ndarray, cell_m: float, salt: int = 0) -> np.ndarray:
    cells = np.floor(points / cell_m).astype(np.int64)
    return _hash01(cells[:, 0], cells[:, 1], cells[:, 2], salt)


def surface_albedo(
    prims: Primitives, ground: GroundMap, index: np.ndarray, points_town: np.ndarray
) -> np.ndarray:
    """(r, 3) textured albedo at hit points (``index`` >= 0 or ``GROUND_INDEX``)."""
    albedo = np.zeros((len(index), 3), np.float32)
    is_ground = index == GROUND_INDEX
    if is_ground.any():
        pts = points_town[is_ground]
        code = ground.code_at(pts[:, 0], pts[:, 1])
        base = GROUND_ALBEDO[code]
        grain = 0.85 + 0.3 * _noise(pts, 0.35, 1)[:, None]
        tiles = np.ones(len(pts), np.float32)
        sidewalk = code == 2
        frac = np.abs(np.stack([pts[:, 0] % 0.6, pts[:, 1] % 0.6], -1))
        tiles[sidewalk & (frac.min(-1) < 0.05)] = 0.7
        ground_albedo = base * grain * tiles[:, None]
        ground_albedo[code == GROUND_MARKING] = GROUND_ALBEDO[GROUND_MARKING]
        albedo[is_ground] = ground_albedo
    obj = index >= 0
    if obj.any():
        p = index[obj]
        local = points_town[obj] - prims.centre_m[p]
        base = prims.albedo[p].copy()
        tex = prims.texture[p]
        factor = 0.9 + 0.2 * _noise(local, 0.25, 2)
        foliage = tex == TEX_FOLIAGE
        factor[foliage] = 0.55 + 0.9 * _noise(local[foliage], 0.18, 3)
        stripes = tex == TEX_STRIPES
        band = (np.floor((local[stripes, 2] + 10.0) / 0.25) % 2) == 0
        stripe_rgb = np.where(band[:, None], base[stripes], np.array([0.85, 0.1, 0.1], np.float32))
        base[stripes] = stripe_rgb
        facade = tex == TEX_FACADE
        if facade.any():
            lp = local[facade]
            along = lp[:, 0] + lp[:, 1]
            window = (
                ((along % 3.0) > 1.0)
                & ((along % 3.0) < 2.4)
                & ((lp[:, 2] + 50.0) % 3.2 > 1.2)
                & ((lp[:, 2] + 50.0) % 3.2 < 2.6)
            )
            fb = base[facade]
            fb[window] = np.array([0.2, 0.25, 0.35], np.float32)
            base[facade] = fb
        glass = tex == TEX_GLASS
        if glass.any():
            # Dark window bands on the upper half of vehicle bodies and cabins.
            lp = local[glass]
            band = (lp[:, 2] > 0.0) & (((lp[:, 2] + 50.0) % 1.4) > 0.7)
            gb = base[glass]
            gb[band] = gb[band] * 0.3
            base[glass] = gb
        albedo[obj] = base * factor[:, None]
    return albedo


def surface_normals(prims: Primitives, index: np.ndarray, points_town: np.ndarray) -> np.ndarray:
    """(r, 3) unit normals at hit points: +z on the ground, the primitive's surface normal else."""
    normal = np.zeros_like(points_town)
    normal[:, 2] = 1.0
    obj = index >= 0
    if obj.any():
        normal[obj] = normals_at(prims, index[obj], points_town[obj])
    return normal
