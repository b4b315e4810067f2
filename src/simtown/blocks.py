"""The town beside the streets: the blocks between them (built, parks, plazas) and the street
furniture (trees, street lights) on the main road's sidewalks."""

from __future__ import annotations

from simtown.primitives import TEX_FACADE, TEX_FOLIAGE, TEX_NOISE
from simtown.roadworks import ConstructionZone
from simtown.streets import StreetGrid
from simtown.templates import add_box_object, add_bush, add_pole, add_tree
from simtown.world import (
    ALBEDO,
    BACK_HALF_WIDTH_M,
    CROSS_HALF_WIDTH_M,
    FACADE_TINTS,
    GROUND_SIDEWALK,
    MAIN_HALF_WIDTH_M,
    SIDEWALK_WIDTH_M,
    GroundMap,
    WorldBuilder,
)


def fill_blocks(b: WorldBuilder, streets: StreetGrid, zone: ConstructionZone) -> None:
    """Fill every block between the streets, keeping clear of the construction zone."""
    ground = streets.ground
    x_min, x_max, y_min, y_max = streets.x_min_m, streets.x_max_m, streets.y_min_m, streets.y_max_m
    crosses, backs = streets.crosses_m, streets.backs_m
    sw = SIDEWALK_WIDTH_M
    kerb = streets.kerb_m
    cz_x0, cz_x1 = zone.x0_m, zone.x1_m
    xs = [
        x_min,
        *[
            v
            for xc in crosses
            for v in (xc - CROSS_HALF_WIDTH_M - sw, xc + CROSS_HALF_WIDTH_M + sw)
        ],
        x_max,
    ]
    ys = [
        y_min,
        backs[0] - BACK_HALF_WIDTH_M - sw,
        backs[0] + BACK_HALF_WIDTH_M + sw,
        -kerb,
        kerb,
        backs[1] - BACK_HALF_WIDTH_M - sw,
        backs[1] + BACK_HALF_WIDTH_M + sw,
        y_max,
    ]
    for i in range(0, len(xs) - 1, 2):
        bx0, bx1 = xs[i], xs[i + 1]
        if bx1 - bx0 < 5:
            continue
        for j in range(0, len(ys) - 1, 2):
            by0, by1 = ys[j], ys[j + 1]
            if by1 - by0 < 5:
                continue
            exclusion = (cz_x0 - 2.0, cz_x1 + 2.0, kerb, kerb + 14.0)
            _fill_block(b, ground, (bx0, bx1, by0, by1), exclusion)


def add_street_furniture(b: WorldBuilder, streets: StreetGrid, zone: ConstructionZone) -> None:
    """Trees and street lights along both main road sidewalks (not at crossings or the zone)."""
    rng = b.rng
    x_min, x_max = streets.x_min_m, streets.x_max_m
    near_cross = streets.near_cross
    cz_x0, cz_x1 = zone.x0_m, zone.x1_m
    for side in (-1.0, 1.0):
        x = x_min + rng.uniform(0, 10)
        while x < x_max:
            if not near_cross(x, 1.0) and not (side > 0 and cz_x0 - 3 < x < cz_x1 + 3):
                add_tree(b, x, side * (MAIN_HALF_WIDTH_M + 1.0), scale=rng.uniform(0.8, 1.1))
            x += rng.uniform(9.0, 16.0)
        x = x_min + rng.uniform(0, 20)
        while x < x_max:
            if not near_cross(x, 1.0) and not (side > 0 and cz_x0 - 3 < x < cz_x1 + 3):
                add_pole(b, x, side * (MAIN_HALF_WIDTH_M + 0.35))
            x += rng.uniform(25.0, 35.0)


def _fill_block(
    b: WorldBuilder,
    ground: GroundMap,
    rect: tuple[float, float, float, float],
    exclusion: tuple[float, float, float, float],
) -> None:
    """Fill one block: built (facades along the streets), park, or plaza."""
    rng = b.rng
    x0, x1, y0, y1 = rect
    kind = rng.choice(("built", "park", "plaza"), p=(0.6, 0.28, 0.12))

    def excluded(xa: float, xb: float, ya: float, yb: float) -> bool:
        ex0, ex1, ey0, ey1 = exclusion
        return xa < ex1 and xb > ex0 and ya < ey1 and yb > ey0

    if kind == "plaza":
        ground.fill(x0 + 4, x1 - 4, y0 + 4, y1 - 4, GROUND_SIDEWALK)
    if kind in ("park", "plaza"):
        area = (x1 - x0) * (y1 - y0)
        n_trees = int(area / (90.0 if kind == "park" else 260.0))
        for _ in range(n_trees):
            tx, ty = rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)
            if not excluded(tx - 3, tx + 3, ty - 3, ty + 3):
                add_tree(b, tx, ty, scale=rng.uniform(0.8, 1.4))
        for _ in range(int(area / (60.0 if kind == "park" else 400.0))):
            tx, ty = rng.uniform(x0 + 1, x1 - 1), rng.uniform(y0 + 1, y1 - 1)
            if not excluded(tx - 1.5, tx + 1.5, ty - 1.5, ty + 1.5):
                add_bush(b, tx, ty)
        if kind == "plaza":
            for _ in range(int(area / 300.0)):
                tx, ty = rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)
                if not excluded(tx - 1, tx + 1, ty - 1, ty + 1):
                    add_pole(b, tx, ty)
        return

    # Built block: facades along all four edges, set back over a grass strip, with fences or
    # hedges in the gaps.
    setback = rng.uniform(0.0, 1.5)
    max_depth = max(4.0, min(16.0, (y1 - y0) / 2 - 1, (x1 - x0) / 2 - 1))
    for edge in range(4):
        horizontal = edge < 2
        lo, hi = (x0, x1) if horizontal else (y0, y1)
        pos = lo + rng.uniform(0, 3)
        while pos < hi - 4:
            width = min(rng.uniform(8.0, 22.0), hi - pos - 0.5)
            depth = rng.uniform(6.0, max_depth) if max_depth > 6 else max_depth
            height = rng.uniform(4.5, 20.0)
            if horizontal:
                yy = y0 + setback + depth / 2 if edge == 0 else y1 - setback - depth / 2
                cx, cy, hx, hy = pos + width / 2, yy, width / 2, depth / 2
            else:
                xx = x0 + setback + depth / 2 if edge == 2 else x1 - setback - depth / 2
                cx, cy, hx, hy = xx, pos + width / 2, depth / 2, width / 2
            if not excluded(cx - hx, cx + hx, cy - hy, cy + hy):
                tint = FACADE_TINTS[rng.integers(len(FACADE_TINTS))]
                add_box_object(
                    b, "manmade", cx, cy, (hx, hy, height / 2), 0.0, b.jitter(tint), TEX_FACADE
                )
            pos += width
            gap = rng.uniform(0.0, 6.0)
            if gap > 1.5 and hi - pos > 1.0:
                fence_lo, fence_hi = pos, min(pos + gap, hi)
                mid, half = (fence_lo + fence_hi) / 2, (fence_hi - fence_lo) / 2
                line = (
                    (y0 + 0.3 if edge == 0 else y1 - 0.3)
                    if horizontal
                    else (x0 + 0.3 if edge == 2 else x1 - 0.3)
                )
                fx, fy = (mid, line) if horizontal else (line, mid)
                fhx, fhy = (half, 0.15) if horizontal else (0.15, half)
                if not excluded(fx - fhx, fx + fhx, fy - fhy, fy + fhy):
                    if rng.uniform() < 0.5:
                        add_box_object(
                            b,
                            "manmade",
                            fx,
                            fy,
                            (fhx, fhy, rng.uniform(0.6, 1.2)),
                            0.0,
                            b.jitter((0.55, 0.55, 0.58)),
                            TEX_NOISE,
                        )
                    else:
                        add_box_object(
                            b,
                            "vegetation",
                            fx,
                            fy,
                            (max(fhx, 0.5), max(fhy, 0.5), 0.7),
                            0.0,
                            b.jitter(ALBEDO["vegetation"], 0.2),
                            TEX_FOLIAGE,
                        )
            pos += gap
