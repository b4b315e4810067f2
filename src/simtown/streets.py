"""The street network of a simtown: the main road, cross and back streets, sidewalks and lane
markings, drawn into the town's ground map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simtown.world import (
    BACK_HALF_WIDTH_M,
    CROSS_HALF_WIDTH_M,
    GROUND_MARKING,
    GROUND_ROAD,
    GROUND_SIDEWALK,
    MAIN_HALF_WIDTH_M,
    MAP_RESOLUTION_M,
    MARGIN_M,
    SIDEWALK_WIDTH_M,
    GroundMap,
)


@dataclass(frozen=True)
class StreetGrid:
    """The streets of one town (town frame, metres; the main road runs along x at y = 0).

    Attributes:
        ground: the ground map the streets are drawn into (road, sidewalk, lane markings).
        x_min_m, x_max_m, y_min_m, y_max_m: the town's extent.
        crosses_m: x of the cross streets' centre lines, ascending.
        backs_m: y of the two back streets' centre lines (right, left of the main road).
    """

    ground: GroundMap
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    crosses_m: tuple[float, ...]
    backs_m: tuple[float, float]

    @property
    def kerb_m(self) -> float:
        """|y| of the main road's outer sidewalk edge."""
        return MAIN_HALF_WIDTH_M + SIDEWALK_WIDTH_M

    def near_cross(self, x_m: float, pad_m: float) -> bool:
        """Whether ``x_m`` is within ``pad_m`` of a cross street's sidewalk."""
        return any(
            abs(x_m - xc) < CROSS_HALF_WIDTH_M + SIDEWALK_WIDTH_M + pad_m for xc in self.crosses_m
        )


def lay_streets(rng: np.random.Generator, path_m: float) -> StreetGrid:
    """Draw the streets of a town around an ego path of ``path_m`` along the main road.

    Args:
        rng: the scene's generator.
        path_m: the ego's travel over the scene (sets the town's extent along x).
    """
    x_min, x_max = -MARGIN_M, path_m + MARGIN_M
    y_min, y_max = -MARGIN_M, MARGIN_M
    res = MAP_RESOLUTION_M
    shape = (int(np.ceil((x_max - x_min) / res)), int(np.ceil((y_max - y_min) / res)))
    ground = GroundMap((x_min, y_min), res, np.zeros(shape, np.uint8))

    # Streets: a cross street ahead of the start (the ego passes the intersection when the
    # scene is long enough), more every ~100 m, and two back streets parallel to the main road.
    first_cross = float(rng.uniform(0.2 * path_m + 12.0, 0.8 * path_m + 30.0))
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
    return StreetGrid(ground, x_min, x_max, y_min, y_max, tuple(crosses), (backs[0], backs[1]))
