"""Roadworks of a simtown: the construction zone beside the main road (barriers, cones, a
construction vehicle) and a run of jersey barriers on its centre line."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simtown.primitives import CYLINDER, TEX_STRIPES
from simtown.streets import StreetGrid
from simtown.templates import add_box_object, vehicle_parts
from simtown.world import (
    ALBEDO,
    CATEGORY_OF_CLASS,
    MAIN_HALF_WIDTH_M,
    SIDEWALK_WIDTH_M,
    WorldBuilder,
)


@dataclass(frozen=True)
class ConstructionZone:
    """The construction zone's extent along the main road (town frame, on its left side).

    Attributes:
        x0_m, x1_m: start and end x of the zone.
    """

    x0_m: float
    x1_m: float


def add_roadworks(b: WorldBuilder, streets: StreetGrid, path_m: float) -> ConstructionZone:
    """Place the construction zone and the median barriers near the ego's path of ``path_m``."""
    rng = b.rng
    sw = SIDEWALK_WIDTH_M
    near_cross = streets.near_cross
    # Construction zone on the far (left) side, close to the ego path.
    cz_x0 = float(rng.uniform(-5.0, max(0.0, path_m) + 15.0))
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
    x = float(rng.uniform(-20.0, max(0.0, path_m) + 10.0))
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
    return ConstructionZone(cz_x0, cz_x1)
