"""The simtown layout: street grid, ground map, blocks (built, parks, plazas), the construction
zone and lane traffic, drawn into a :class:`~simtown.world.World` (``generate_world``)."""

from __future__ import annotations

import numpy as np

from simtown.primitives import (
    BOX,
    CYLINDER,
    TEX_FACADE,
    TEX_FOLIAGE,
    TEX_GLASS,
    TEX_NOISE,
    TEX_STRIPES,
)
from simtown.templates import (
    add_box_object,
    add_bush,
    add_pole,
    add_tree,
    pedestrian_parts,
    vehicle_parts,
)
from simtown.world import (
    ALBEDO,
    BACK_HALF_WIDTH_M,
    CATEGORY_OF_CLASS,
    CROSS_HALF_WIDTH_M,
    EGO_LANE_Y_M,
    FACADE_TINTS,
    GROUND_MARKING,
    GROUND_ROAD,
    GROUND_SIDEWALK,
    KEYFRAME_PERIOD_S,
    MAIN_HALF_WIDTH_M,
    MAP_RESOLUTION_M,
    MARGIN_M,
    SIDEWALK_WIDTH_M,
    GroundMap,
    World,
    WorldBuilder,
)


def _lane_traffic(
    b: WorldBuilder,
    lane_y: float,
    direction: int,
    speed: float,
    x_lo: float,
    x_hi: float,
    required: list[tuple[float, str]],
    fill_classes: tuple[str, ...],
    fill_p: np.ndarray,
    gap_range: tuple[float, float],
    reserved: tuple[tuple[float, float], ...] = (),
) -> None:
    """Fill one lane with vehicles at constant ``speed`` (same for all, so none collide).

    ``required`` vehicles (x at t = 0, class) are placed first; fill vehicles skip any interval
    that overlaps them or a ``reserved`` interval (the ego in its own lane). A "trailer" is a
    tractor unit (truck) pulling a trailer, as two objects.
    """
    rng = b.rng
    occupied: list[tuple[float, float]] = list(reserved)
    plans: list[tuple[float, str, bool]] = [(x, c, True) for x, c in required]
    x = x_lo + rng.uniform(0, gap_range[1])
    while x < x_hi:
        plans.append((x, str(rng.choice(fill_classes, p=fill_p)), False))
        x += rng.uniform(*gap_range) + 8.0
    yaw = 0.0 if direction > 0 else np.pi
    velocity = (direction * speed, 0.0)
    for x0, cls, is_required in plans:
        if cls == "trailer":
            tractor = [
                (
                    BOX,
                    (0, 0, 1.65),
                    (1.2, 1.25, 1.35),
                    "truck",
                    b.jitter(ALBEDO["truck"], 0.15),
                    TEX_GLASS,
                )
            ]
            trailer = vehicle_parts(b, "trailer")
            trailer_len = 2 * trailer[0][2][0]
            units = [(tractor, "truck", 0.0), (trailer, "trailer", -(1.2 + 0.4 + trailer_len / 2))]
            lo, hi = x0 - 1.2 - 0.4 - trailer_len - 1.5, x0 + 1.2 + 1.5
        else:
            parts = vehicle_parts(b, cls)
            length = max(2 * p[2][0] + 2 * abs(p[1][0]) for p in parts)
            units = [(parts, cls, 0.0)]
            lo, hi = x0 - length / 2 - 1.5, x0 + length / 2 + 1.5
        if direction < 0:  # the tractor leads in the direction of travel
            lo, hi = 2 * x0 - hi, 2 * x0 - lo
        if not is_required and any(lo < o_hi and hi > o_lo for o_lo, o_hi in occupied):
            continue
        occupied.append((lo, hi))
        for parts, unit_cls, offset in units:
            b.add_object(
                parts, (x0 + direction * offset, lane_y), yaw, velocity, CATEGORY_OF_CLASS[unit_cls]
            )


def generate_world(rng: np.random.Generator, n_frames: int) -> World:
    """Generate one scene's town and traffic for ``n_frames`` keyframes at 2 Hz.

    Args:
        rng: the scene's generator (all randomness comes from it).
        n_frames: number of keyframes (sets the path length and the town extent).
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    b = WorldBuilder(rng)
    duration = (n_frames - 1) * KEYFRAME_PERIOD_S
    ego_speed = float(rng.uniform(5.0, 10.0))
    path = ego_speed * duration
    x_min, x_max = -MARGIN_M, path + MARGIN_M
    y_min, y_max = -MARGIN_M, MARGIN_M
    res = MAP_RESOLUTION_M
    shape = (int(np.ceil((x_max - x_min) / res)), int(np.ceil((y_max - y_min) / res)))
    ground = GroundMap((x_min, y_min), res, np.zeros(shape, np.uint8))

    # Streets: a cross street ahead of the start (the ego passes the intersection when the
    # scene is long enough), more every ~100 m, and two back streets parallel to the main road.
    first_cross = float(rng.uniform(0.2 * path + 12.0, 0.8 * path + 30.0))
    crosses = [first_cross]
    while crosses[-1] < x_max:
        crosses.append(crosses[-1] + rng.uniform(85.0, 125.0))
    while crosses[0] > x_min:
        crosses.insert(0, crosses[0] - rng.uniform(85.0, 125.0))
    backs = [-float(rng.uniform(50.0, 70.0)), float(rng.uniform(50.0, 70.0))]
    sw = SIDEWALK_WIDTH_M
    ground.fill(x_min, x_max, -MAIN_HALF_WIDTH_M - sw, MAIN_HALF_WIDTH_M + sw, GROUND_SIDEWALK)
    for yb in backs:
        ground.fill(
            x_min, x_max, yb - BACK_HALF_WIDTH_M - sw, yb + BACK_HALF_WIDTH_M + sw, GROUND_SIDEWALK
        )
    for xc in crosses:
        ground.fill(
            xc - CROSS_HALF_WIDTH_M - sw,
            xc + CROSS_HALF_WIDTH_M + sw,
            y_min,
            y_max,
            GROUND_SIDEWALK,
        )
    ground.fill(x_min, x_max, -MAIN_HALF_WIDTH_M, MAIN_HALF_WIDTH_M, GROUND_ROAD)
    for yb in backs:
        ground.fill(x_min, x_max, yb - BACK_HALF_WIDTH_M, yb + BACK_HALF_WIDTH_M, GROUND_ROAD)
    for xc in crosses:
        ground.fill(xc - CROSS_HALF_WIDTH_M, xc + CROSS_HALF_WIDTH_M, y_min, y_max, GROUND_ROAD)
    # Lane markings on the main road: a solid centre line, dashed lane lines, kept out of
    # intersections.
    x = x_min
    while x < x_max:
        if all(abs(x - xc) > CROSS_HALF_WIDTH_M + 3.0 for xc in crosses):
            ground.fill(x, x + 3.0, -3.6, -3.45, GROUND_MARKING)
            ground.fill(x, x + 3.0, 3.45, 3.6, GROUND_MARKING)
            ground.fill(x, x + 9.0, -0.2, 0.2, GROUND_MARKING)
        x += 9.0

    def near_cross(xv: float, pad: float) -> bool:
        return any(abs(xv - xc) < CROSS_HALF_WIDTH_M + sw + pad for xc in crosses)

    # Construction zone on the far (left) side, close to the ego path.
    cz_x0 = float(rng.uniform(-5.0, max(0.0, path) + 15.0))
    while near_cross(cz_x0, 12.0) or near_cross(cz_x0 + 16.0, 12.0):
        cz_x0 += 7.0
    cz_x1 = cz_x0 + 16.0
    cz_side = 1.0
    kerb = MAIN_HALF_WIDTH_M + sw
    x = cz_x0
    barrier_col = np.array(ALBEDO["barrier"])
    while x < cz_x1:
        add_box_object(
            b,
            "barrier",
            x + 1.0,
            cz_side * (kerb + 0.4),
            (1.0, 0.25, 0.5),
            0.0,
            barrier_col,
            TEX_STRIPES,
            category=CATEGORY_OF_CLASS["barrier"],
        )
        x += 2.2
    for k in range(int(rng.integers(5, 9))):
        cx = cz_x0 + 1.0 + k * (cz_x1 - cz_x0 - 2.0) / 8
        b.add_object(
            [
                (
                    CYLINDER,
                    (0, 0, 0.35),
                    (0.17, 0.17, 0.35),
                    "traffic_cone",
                    np.array(ALBEDO["traffic_cone"]),
                    TEX_STRIPES,
                )
            ],
            (cx, cz_side * (MAIN_HALF_WIDTH_M + 0.5)),
            category=CATEGORY_OF_CLASS["traffic_cone"],
        )
    # A run of jersey barriers on the main road's centre line (the lanes at |y| = 1.75 m
    # leave 0.45 m of clearance), starting near the ego's path.
    x = float(rng.uniform(-20.0, max(0.0, path) + 10.0))
    median_end = x + float(rng.uniform(20.0, 40.0))
    while x < median_end:
        if not near_cross(x, 0.0):
            add_box_object(
                b,
                "barrier",
                x + 1.0,
                0.0,
                (1.0, 0.25, 0.45),
                0.0,
                barrier_col,
                TEX_STRIPES,
                category=CATEGORY_OF_CLASS["barrier"],
            )
        x += 2.1
    b.add_object(
        vehicle_parts(b, "construction_vehicle"),
        (cz_x0 + 5.0, cz_side * (kerb + 5.5)),
        0.0,
        (float(rng.uniform(0.3, 0.8)), 0.0),
        CATEGORY_OF_CLASS["construction_vehicle"],
    )

    # Blocks between streets.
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

    # Street furniture on the main road sidewalks: trees and street lights.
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

    # Traffic on the main road. The ego lane moves with the ego; the others at their own speed.
    t_mid = duration / 2
    ego_x_mid = ego_speed * t_mid
    fill = ("car", "truck", "bus", "trailer", "motorcycle")
    fill_p = np.array([0.80, 0.10, 0.03, 0.03, 0.04])
    _lane_traffic(
        b,
        EGO_LANE_Y_M,
        1,
        ego_speed,
        x_min,
        x_max,
        [(rng.uniform(11.0, 18.0), "car"), (-rng.uniform(11.0, 16.0), "car")],
        fill,
        fill_p,
        (10.0, 40.0),
        reserved=((-4.0, 4.0),),
    )
    s_right = float(rng.uniform(4.0, 11.0))
    _lane_traffic(
        b,
        -5.25,
        1,
        s_right,
        x_min,
        x_max,
        [
            (ego_x_mid - s_right * t_mid + rng.uniform(-6.0, 6.0), "motorcycle"),
            (ego_x_mid - s_right * t_mid + rng.uniform(-30.0, -18.0), "truck"),
        ],
        fill,
        fill_p,
        (8.0, 35.0),
    )
    s_left = float(rng.uniform(5.0, 11.0))
    _lane_traffic(
        b,
        1.75,
        -1,
        s_left,
        x_min,
        x_max,
        [(ego_x_mid + s_left * t_mid + rng.uniform(-10.0, 10.0), "bus")],
        fill,
        fill_p,
        (8.0, 35.0),
    )
    s_far = float(rng.uniform(4.0, 9.0))
    _lane_traffic(
        b,
        5.25,
        -1,
        s_far,
        x_min,
        x_max,
        [
            (ego_x_mid + s_far * t_mid + rng.uniform(-15.0, 5.0), "trailer"),
            (ego_x_mid + s_far * t_mid + rng.uniform(-12.0, 12.0) - 30.0, "car"),
        ],
        fill,
        fill_p,
        (8.0, 35.0),
    )

    # Parked vehicles along the cross streets, facing along the street.
    for xc in crosses:
        for side in (-1.0, 1.0):
            y = MAIN_HALF_WIDTH_M + sw + rng.uniform(3.0, 8.0)
            while y < MARGIN_M:
                for sy in (-1.0, 1.0):
                    if rng.uniform() < 0.55:
                        cls = str(rng.choice(("car", "truck", "trailer"), p=(0.85, 0.1, 0.05)))
                        parts = vehicle_parts(b, cls)
                        b.add_object(
                            parts,
                            (xc + side * (CROSS_HALF_WIDTH_M - 1.3), sy * y),
                            np.pi / 2 * sy,
                            category=CATEGORY_OF_CLASS[cls],
                        )
                y += rng.uniform(11.0, 16.0)

    # Cyclist at the right kerb and parked bicycles / a parked motorcycle near the path.
    s_bike = float(rng.uniform(3.0, 5.5))
    b.add_object(
        [
            *vehicle_parts(b, "bicycle"),
            (
                CYLINDER,
                (0, 0, 1.3),
                (0.22, 0.22, 0.4),
                "bicycle",
                b.jitter(ALBEDO["bicycle"]),
                TEX_NOISE,
            ),
        ],
        (ego_x_mid - s_bike * t_mid + rng.uniform(-8.0, 12.0), -6.55),
        0.0,
        (s_bike, 0.0),
        CATEGORY_OF_CLASS["bicycle"],
    )
    for _ in range(int(rng.integers(2, 5))):
        bx = float(rng.uniform(-15.0, path + 25.0))
        if near_cross(bx, 1.0):
            continue
        b.add_object(
            vehicle_parts(b, "bicycle"),
            (bx, -(MAIN_HALF_WIDTH_M + 2.3)),
            np.pi / 2,
            category=CATEGORY_OF_CLASS["bicycle"],
        )
    b.add_object(
        vehicle_parts(b, "motorcycle")[:1],
        (float(rng.uniform(0.0, path + 20.0)), -(MAIN_HALF_WIDTH_M + 0.7)),
        0.0,
        category=CATEGORY_OF_CLASS["motorcycle"],
    )

    # Pedestrians walking along the main sidewalks (some standing), guaranteed near the path.
    n_peds = int(rng.integers(14, 24))
    for k in range(n_peds):
        side = -1.0 if k % 2 == 0 else 1.0
        near = k < 4
        px = float(rng.uniform(-10.0, path + 25.0) if near else rng.uniform(x_min + 10, x_max - 10))
        py = side * (MAIN_HALF_WIDTH_M + rng.uniform(1.8, 2.7))
        speed = (
            0.0 if rng.uniform() < 0.2 else float(rng.uniform(0.8, 1.6)) * rng.choice((-1.0, 1.0))
        )
        if side > 0 and cz_x0 - 2 < px + speed * t_mid < cz_x1 + 2:
            py = side * (MAIN_HALF_WIDTH_M + 2.6)
        b.add_object(
            pedestrian_parts(b),
            (px, py),
            0.0 if speed >= 0 else np.pi,
            (speed, 0.0),
            CATEGORY_OF_CLASS["pedestrian"],
        )

    prims, objects = b.build()
    return World(ground, prims, objects, ego_speed, (0.0, EGO_LANE_Y_M), duration)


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
