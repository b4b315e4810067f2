"""Class tables as data: Occ3D-nuScenes labels, the 15 trained classes, and the supplement's tables.

Two label spaces are used throughout the project:

* **Occ3D ids** (0..17): the ground-truth voxel labels of Occ3D-nuScenes, 17 = free. Metrics and
  predictions written to disk use this space.
* **Trained ids** (0..14): the 15 classes of the self-supervised protocol (Occ3D without
  ``others`` and ``other_flat``), in Occ3D order. Supervision targets and the semantic head use
  this space; ``UNKNOWN_TRAIN_ID`` (-1) marks an unknown or free target.
"""

from __future__ import annotations

from typing import Final

OCC3D_CLASS_NAMES: Final[tuple[str, ...]] = (
    "others",
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
    "driveable_surface",
    "other_flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
    "free",
)
NUM_OCC3D_CLASSES: Final[int] = len(OCC3D_CLASS_NAMES)  # 18, including free
OCC3D_FREE_ID: Final[int] = 17
OCC3D_OTHERS_ID: Final[int] = 0
OCC3D_OTHER_FLAT_ID: Final[int] = 12

# The 15 classes of the paper's tables (supplement, table "Semantic classes"), in Occ3D order.
TRAIN_CLASS_NAMES: Final[tuple[str, ...]] = tuple(
    n for n in OCC3D_CLASS_NAMES if n not in ("others", "other_flat", "free")
)
NUM_TRAIN_CLASSES: Final[int] = len(TRAIN_CLASS_NAMES)  # 15
UNKNOWN_TRAIN_ID: Final[int] = -1

#: ``TRAIN_TO_OCC3D[train_id]`` is the Occ3D id of a trained class.
TRAIN_TO_OCC3D: Final[tuple[int, ...]] = tuple(
    OCC3D_CLASS_NAMES.index(n) for n in TRAIN_CLASS_NAMES
)
#: ``OCC3D_TO_TRAIN[occ3d_id]`` is the trained id, or -1 for others, other_flat and free.
OCC3D_TO_TRAIN: Final[tuple[int, ...]] = tuple(
    TRAIN_CLASS_NAMES.index(n) if n in TRAIN_CLASS_NAMES else UNKNOWN_TRAIN_ID
    for n in OCC3D_CLASS_NAMES
)

#: Occ3D ids averaged by the "occ3d" protocol (classes 0..16, free excluded).
OCC3D_EVAL_IDS: Final[tuple[int, ...]] = tuple(range(17))
#: Occ3D ids averaged by the self-supervised protocol of the paper (15 classes).
SELF_SUPERVISED_EVAL_IDS: Final[tuple[int, ...]] = TRAIN_TO_OCC3D

DYNAMIC_CLASS_NAMES: Final[tuple[str, ...]] = (
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "trailer",
    "truck",
)
STATIC_CLASS_NAMES: Final[tuple[str, ...]] = tuple(
    n for n in TRAIN_CLASS_NAMES if n not in DYNAMIC_CLASS_NAMES
)
DYNAMIC_OCC3D_IDS: Final[tuple[int, ...]] = tuple(
    OCC3D_CLASS_NAMES.index(n) for n in DYNAMIC_CLASS_NAMES
)
DYNAMIC_TRAIN_IDS: Final[tuple[int, ...]] = tuple(
    TRAIN_CLASS_NAMES.index(n) for n in DYNAMIC_CLASS_NAMES
)

# nuScenes-lidarseg category name -> Occ3D id (the 16-class lidarseg challenge grouping that
# Occ3D-nuScenes uses; everything not listed, e.g. animal, debris, vehicle.ego, is "others").
LIDARSEG_TO_OCC3D: Final[dict[str, int]] = {
    "noise": 0,
    "animal": 0,
    "human.pedestrian.adult": 7,
    "human.pedestrian.child": 7,
    "human.pedestrian.construction_worker": 7,
    "human.pedestrian.personal_mobility": 0,
    "human.pedestrian.police_officer": 7,
    "human.pedestrian.stroller": 0,
    "human.pedestrian.wheelchair": 0,
    "movable_object.barrier": 1,
    "movable_object.debris": 0,
    "movable_object.pushable_pullable": 0,
    "movable_object.trafficcone": 8,
    "static_object.bicycle_rack": 0,
    "vehicle.bicycle": 2,
    "vehicle.bus.bendy": 3,
    "vehicle.bus.rigid": 3,
    "vehicle.car": 4,
    "vehicle.construction": 5,
    "vehicle.emergency.ambulance": 0,
    "vehicle.emergency.police": 0,
    "vehicle.motorcycle": 6,
    "vehicle.trailer": 9,
    "vehicle.truck": 10,
    "flat.driveable_surface": 11,
    "flat.other": 12,
    "flat.sidewalk": 13,
    "flat.terrain": 14,
    "static.manmade": 15,
    "static.other": 0,
    "static.vegetation": 16,
    "vehicle.ego": 0,
}

# GroundedSAM prompt vocabulary (supplement, table "Semantic classes", as in GaussianFlowOcc),
# keyed by trained class name.
GROUNDED_SAM_PROMPTS: Final[dict[str, tuple[str, ...]]] = {
    "barrier": ("barricade", "barrier"),
    "traffic_cone": ("traffic-cone",),
    "sidewalk": ("sidewalk", "walkway"),
    "driveable_surface": ("highway", "street"),
    "terrain": ("grass", "sand", "gravel", "terrain"),
    "vegetation": ("bush", "plants", "tree"),
    "manmade": ("building", "wall", "fence", "pole", "sign", "light", "bridge", "billboard"),
    "bicycle": ("bicycle",),
    "motorcycle": ("motorcycle", "scooter"),
    "construction_vehicle": ("excavator", "crane"),
    "pedestrian": ("person", "pedestrian"),
    "trailer": ("trailer",),
    "truck": ("lorry", "truck", "tractor"),
    "bus": ("bus",),
    "car": ("car", "vehicle", "sedan", "van", "jeep"),
}

# Per-class point-cloud frequency in percent (supplement, table "Per-class point cloud
# frequency"), keyed by trained class name.
LIDAR_CLASS_FREQUENCY_PCT: Final[dict[str, float]] = {
    "barrier": 1.11,
    "bicycle": 0.02,
    "bus": 0.55,
    "car": 4.65,
    "construction_vehicle": 0.19,
    "driveable_surface": 37.93,
    "manmade": 21.30,
    "motorcycle": 0.05,
    "pedestrian": 0.28,
    "sidewalk": 8.37,
    "terrain": 8.24,
    "traffic_cone": 0.09,
    "trailer": 0.66,
    "truck": 1.93,
    "vegetation": 14.63,
}
PSEUDO_CLASS_FREQUENCY_PCT: Final[dict[str, float]] = {
    "barrier": 2.12,
    "bicycle": 0.03,
    "bus": 0.71,
    "car": 6.89,
    "construction_vehicle": 0.13,
    "driveable_surface": 21.88,
    "manmade": 35.31,
    "motorcycle": 0.04,
    "pedestrian": 0.35,
    "sidewalk": 6.04,
    "terrain": 7.31,
    "traffic_cone": 0.11,
    "trailer": 0.08,
    "truck": 1.86,
    "vegetation": 17.15,
}
CLASS_FREQUENCY_TABLES: Final[dict[str, dict[str, float]]] = {
    "lidar": LIDAR_CLASS_FREQUENCY_PCT,
    "pseudo": PSEUDO_CLASS_FREQUENCY_PCT,
}


def class_frequencies(source: str) -> tuple[float, ...]:
    """Return the supplement's class frequencies (percent) in trained-id order.

    Args:
        source: ``"lidar"`` or ``"pseudo"``; the paper uses the lidar table for the union source.
    """
    if source not in CLASS_FREQUENCY_TABLES:
        raise ValueError(
            f"unknown frequency table {source!r}; expected one of {sorted(CLASS_FREQUENCY_TABLES)}"
        )
    table = CLASS_FREQUENCY_TABLES[source]
    return tuple(table[name] for name in TRAIN_CLASS_NAMES)
