"""Simtown object templates: vehicles, pedestrians, trees, bushes, poles and boxes as primitive
parts, added to a :class:`~simtown.world.WorldBuilder`."""

from __future__ import annotations

import numpy as np

from simtown.primitives import (
    BOX,
    CYLINDER,
    ELLIPSOID,
    TEX_FOLIAGE,
    TEX_GLASS,
    TEX_NOISE,
    TEX_STRIPES,
)
from simtown.world import (
    ALBEDO,
    WorldBuilder,
)


def vehicle_parts(b: WorldBuilder, cls: str) -> list[tuple]:
    """Parts of a vehicle of class ``cls`` in its frame (x forward, origin on the ground)."""
    rng = b.rng
    col = b.jitter(ALBEDO[cls], 0.15)
    glass = np.array([0.12, 0.14, 0.18])
    if cls == "car":
        length, width = rng.uniform(4.0, 4.9), rng.uniform(1.75, 2.0)
        body_h = rng.uniform(0.7, 0.9)
        return [
            (
                BOX,
                (0, 0, 0.2 + body_h / 2),
                (length / 2, width / 2, body_h / 2),
                cls,
                col,
                TEX_NOISE,
            ),
            (
                BOX,
                (-0.2, 0, 0.2 + body_h + 0.3),
                (length * 0.28, width * 0.45, 0.3),
                cls,
                glass,
                TEX_GLASS,
            ),
        ]
    if cls == "truck":
        length, width = rng.uniform(6.5, 9.0), rng.uniform(2.3, 2.6)
        height = rng.uniform(2.8, 3.6)
        return [
            (
                BOX,
                (-0.8, 0, 0.4 + height / 2),
                ((length - 2.2) / 2, width / 2, height / 2),
                cls,
                col,
                TEX_NOISE,
            ),
            (
                BOX,
                (length / 2 - 1.1, 0, 0.3 + 1.35),
                (1.0, width / 2 - 0.05, 1.35),
                cls,
                col * 0.8,
                TEX_GLASS,
            ),
        ]
    if cls == "bus":
        length, width, height = rng.uniform(10.5, 12.5), 2.55, rng.uniform(3.0, 3.4)
        return [
            (
                BOX,
                (0, 0, 0.3 + height / 2),
                (length / 2, width / 2, height / 2),
                cls,
                col,
                TEX_GLASS,
            )
        ]
    if cls == "trailer":
        length, width, height = rng.uniform(8.0, 12.0), 2.5, rng.uniform(3.0, 3.6)
        return [
            (
                BOX,
                (0, 0, 0.5 + height / 2),
                (length / 2, width / 2, height / 2),
                cls,
                col,
                TEX_NOISE,
            )
        ]
    if cls == "construction_vehicle":
        return [
            (BOX, (0, 0, 1.5), (3.0, 1.4, 1.2), cls, col, TEX_NOISE),
            (BOX, (-0.5, 0, 3.2), (1.0, 1.0, 0.5), cls, col * 0.9, TEX_GLASS),
            (BOX, (3.2, 0, 2.9), (2.2, 0.3, 0.3), cls, col * 0.8, TEX_STRIPES),
        ]
    if cls == "motorcycle":
        return [
            (BOX, (0, 0, 0.55), (1.05, 0.38, 0.35), cls, col, TEX_NOISE),
            (CYLINDER, (-0.1, 0, 1.25), (0.25, 0.25, 0.35), cls, col * 0.7, TEX_NOISE),
        ]
    if cls == "bicycle":
        return [
            (BOX, (0, 0, 0.5), (0.85, 0.12, 0.4), cls, col, TEX_STRIPES),
        ]
    raise ValueError(f"no vehicle template for class {cls!r}")


def pedestrian_parts(b: WorldBuilder) -> list[tuple]:
    height = b.rng.uniform(1.55, 1.9)
    col = b.jitter(ALBEDO["pedestrian"], 0.2)
    return [
        (
            CYLINDER,
            (0, 0, (height - 0.25) / 2),
            (0.27, 0.27, (height - 0.25) / 2),
            "pedestrian",
            col,
            TEX_NOISE,
        ),
        (
            ELLIPSOID,
            (0, 0, height - 0.12),
            (0.13, 0.13, 0.13),
            "pedestrian",
            np.array([0.85, 0.65, 0.5]),
            TEX_NOISE,
        ),
    ]


def add_tree(b: WorldBuilder, x: float, y: float, scale: float = 1.0) -> None:
    rng = b.rng
    trunk_h = rng.uniform(1.8, 3.2) * scale
    crown_r = rng.uniform(1.6, 3.0) * scale
    crown_h = rng.uniform(1.4, 2.4) * scale
    b.add_object(
        [
            (
                CYLINDER,
                (0, 0, trunk_h / 2),
                (0.2 * scale, 0.2 * scale, trunk_h / 2),
                "vegetation",
                b.jitter(ALBEDO["trunk"]),
                TEX_NOISE,
            ),
            (
                ELLIPSOID,
                (0, 0, trunk_h + crown_h * 0.8),
                (crown_r, crown_r, crown_h),
                "vegetation",
                b.jitter(ALBEDO["vegetation"], 0.2),
                TEX_FOLIAGE,
            ),
        ],
        (x, y),
    )


def add_bush(b: WorldBuilder, x: float, y: float) -> None:
    r = b.rng.uniform(0.5, 1.3)
    b.add_object(
        [
            (
                ELLIPSOID,
                (0, 0, r * 0.6),
                (r, r * b.rng.uniform(0.7, 1.3), r * 0.8),
                "vegetation",
                b.jitter(ALBEDO["vegetation"], 0.2),
                TEX_FOLIAGE,
            )
        ],
        (x, y),
    )


def add_pole(b: WorldBuilder, x: float, y: float) -> None:
    h = b.rng.uniform(5.5, 8.0)
    b.add_object(
        [
            (
                CYLINDER,
                (0, 0, h / 2),
                (0.12, 0.12, h / 2),
                "manmade",
                b.jitter(ALBEDO["pole"]),
                TEX_NOISE,
            ),
            (
                BOX,
                (0, 0, h + 0.1),
                (0.5, 0.25, 0.12),
                "manmade",
                b.jitter(ALBEDO["pole"]),
                TEX_NOISE,
            ),
        ],
        (x, y),
    )


def add_box_object(
    b: WorldBuilder,
    cls: str,
    x: float,
    y: float,
    half: tuple[float, float, float],
    yaw: float,
    albedo: np.ndarray,
    tex: int,
    z0: float = 0.0,
    category: str = "",
) -> int:
    return b.add_object(
        [(BOX, (0, 0, z0 + half[2]), half, cls, albedo, tex)], (x, y), yaw, category=category
    )
