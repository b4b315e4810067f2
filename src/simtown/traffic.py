"""Traffic of a simtown: vehicles in the main road's lanes, parked vehicles and bicycles, a
cyclist, and pedestrians on the sidewalks, all at constant velocity."""

from __future__ import annotations

import numpy as np

from simtown.primitives import BOX, CYLINDER, TEX_GLASS, TEX_NOISE
from simtown.roadworks import ConstructionZone
from simtown.streets import StreetGrid
from simtown.templates import pedestrian_parts, vehicle_parts
from simtown.world import (
    ALBEDO,
    CATEGORY_OF_CLASS,
    CROSS_HALF_WIDTH_M,
    EGO_LANE_Y_M,
    MAIN_HALF_WIDTH_M,
    MARGIN_M,
    SIDEWALK_WIDTH_M,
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


def add_traffic(
    b: WorldBuilder,
    streets: StreetGrid,
    zone: ConstructionZone,
    ego_speed: float,
    duration: float,
) -> None:
    """Add the moving and parked road users of a scene of ``duration`` seconds.

    Args:
        b: the world being built (its generator draws every choice).
        streets: the town's streets.
        zone: the construction zone (pedestrians step around it).
        ego_speed: the ego's speed along the main road, m/s (its lane moves with it).
        duration: the scene's length, s.
    """
    rng = b.rng
    x_min, x_max = streets.x_min_m, streets.x_max_m
    crosses = streets.crosses_m
    near_cross = streets.near_cross
    sw = SIDEWALK_WIDTH_M
    cz_x0, cz_x1 = zone.x0_m, zone.x1_m
    path = ego_speed * duration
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
