"""The fixed Occ3D colour palette (RGB, uint8), one row per Occ3D class id 0..17.

The colours follow the convention of occupancy papers (cars blue, pedestrians red, driveable
surface magenta, vegetation green, ...) so that pictures compare at a glance with published
figures; free space (17) is white.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from queryocc_pl.classes import NUM_OCC3D_CLASSES, OCC3D_CLASS_NAMES

_COLOURS: Final[dict[str, tuple[int, int, int]]] = {
    "others": (0, 0, 0),
    "barrier": (255, 120, 50),
    "bicycle": (255, 192, 203),
    "bus": (255, 255, 0),
    "car": (0, 150, 245),
    "construction_vehicle": (0, 255, 255),
    "motorcycle": (200, 180, 0),
    "pedestrian": (255, 0, 0),
    "traffic_cone": (255, 240, 150),
    "trailer": (135, 60, 0),
    "truck": (160, 32, 240),
    "driveable_surface": (255, 0, 255),
    "other_flat": (139, 137, 137),
    "sidewalk": (75, 0, 75),
    "terrain": (150, 240, 80),
    "manmade": (230, 230, 250),
    "vegetation": (0, 175, 0),
    "free": (255, 255, 255),
}

#: ``(18, 3)`` uint8 RGB colour of each Occ3D class id (row 17 = free).
OCC3D_PALETTE: Final[np.ndarray] = np.array(
    [_COLOURS[name] for name in OCC3D_CLASS_NAMES], dtype=np.uint8
)
OCC3D_PALETTE.setflags(write=False)


def colourise(labels: np.ndarray) -> np.ndarray:
    """RGB picture of an Occ3D label map.

    Args:
        labels: ``(...)`` integer Occ3D ids in ``0..17``.

    Returns:
        ``(..., 3)`` uint8 RGB.

    Raises:
        ValueError: a label outside ``0..17`` (the offending values are named).
    """
    labels = np.asarray(labels)
    if labels.size and (labels.min() < 0 or labels.max() >= NUM_OCC3D_CLASSES):
        bad = np.unique(labels[(labels < 0) | (labels >= NUM_OCC3D_CLASSES)])[:5]
        raise ValueError(f"colourise: labels must be Occ3D ids 0..17, got {bad.tolist()}")
    return OCC3D_PALETTE[labels.astype(np.int64)]
