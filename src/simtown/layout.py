"""The simtown layout: one scene's town and traffic, drawn into a :class:`~simtown.world.World`.

:func:`generate_world` draws, in this order and all from the scene's generator, the ego's speed,
the street grid (:mod:`simtown.streets`), the roadworks (:mod:`simtown.roadworks`), the blocks
and street furniture (:mod:`simtown.blocks`) and the traffic (:mod:`simtown.traffic`).
"""

from __future__ import annotations

import numpy as np

from simtown.blocks import add_street_furniture, fill_blocks
from simtown.roadworks import add_roadworks
from simtown.streets import lay_streets
from simtown.traffic import add_traffic
from simtown.world import EGO_LANE_Y_M, KEYFRAME_PERIOD_S, World, WorldBuilder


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
    streets = lay_streets(rng, path)
    zone = add_roadworks(b, streets, path)
    fill_blocks(b, streets, zone)
    add_street_furniture(b, streets, zone)
    add_traffic(b, streets, zone, ego_speed, duration)
    prims, objects = b.build()
    return World(streets.ground, prims, objects, ego_speed, (0.0, EGO_LANE_Y_M), duration)
