"""nuScenes-lidarseg for simtown: per-point labels of every keyframe LIDAR_TOP sweep, devkit format.

What the devkit reads (``NuScenes`` finds ``lidarseg.json`` in the version folder):

* ``category.json`` with an ``index`` per category (the lidarseg category table: the 23 rows of
  the v1.0 table with their real tokens plus the 9 lidarseg-only categories, ``noise``, the
  ``flat.*`` and ``static.*`` ones and ``vehicle.ego``, whose tokens simtown makes up),
* ``lidarseg.json``: one record ``{token, sample_data_token, filename}`` per keyframe sweep,
* ``lidarseg/v1.0-simtown/<sample_data_token>_lidarseg.bin``: one uint8 ``index`` per point, in
  the ``.pcd.bin``'s point order.

A return on an annotated object takes its object's nuScenes category; any other return takes the
representative category of its trained class (:data:`TRAIN_CLASS_CATEGORY`, e.g. ``manmade`` ->
``static.manmade``); nothing simtown renders is ``noise``, so the labels are the truth.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import numpy as np

from queryocc_pl.atomic_io import atomic_write_bytes
from queryocc_pl.classes import TRAIN_CLASS_NAMES
from queryocc_pl.formats.lidarseg_labels import LIDARSEG_CATEGORY_INDEX
from simtown.world import CATEGORY_OF_CLASS

#: The lidarseg category of a return of each trained class that is not on an annotated object:
#: the things' annotation category, and one category for each stuff class.
TRAIN_CLASS_CATEGORY: Final[dict[str, str]] = {
    **CATEGORY_OF_CLASS,
    "driveable_surface": "flat.driveable_surface",
    "sidewalk": "flat.sidewalk",
    "terrain": "flat.terrain",
    "manmade": "static.manmade",
    "vegetation": "static.vegetation",
}
#: ``(256,)`` uint8: simtown trained id (255 = none) -> lidarseg index (0 = noise).
TRAIN_TO_LIDARSEG_INDEX: Final[np.ndarray] = np.zeros(256, np.uint8)
for _train_id, _name in enumerate(TRAIN_CLASS_NAMES):
    TRAIN_TO_LIDARSEG_INDEX[_train_id] = LIDARSEG_CATEGORY_INDEX[TRAIN_CLASS_CATEGORY[_name]]


def lidarseg_category_table(
    categories: tuple[dict[str, str], ...], make_token: Any
) -> list[dict[str, Any]]:
    """The lidarseg ``category.json``: ``categories`` (the v1.0 rows) with their ``index``, then
    the lidarseg-only categories (token ``make_token("category", name)``), ordered by index."""
    rows = [{**row, "index": LIDARSEG_CATEGORY_INDEX[row["name"]]} for row in categories]
    known = {row["name"] for row in rows}
    for name, index in LIDARSEG_CATEGORY_INDEX.items():
        if name not in known:
            rows.append(
                {
                    "token": make_token("category", name),
                    "name": name,
                    "description": f"nuScenes-lidarseg category {name} (simtown token).",
                    "index": index,
                }
            )
    return sorted(rows, key=lambda row: row["index"])


def point_labels(
    train_id: np.ndarray, object_id: np.ndarray, object_category: tuple[str, ...]
) -> np.ndarray:
    """``(p,)`` uint8 lidarseg indices of a sweep's returns from their trained ids and objects."""
    labels = TRAIN_TO_LIDARSEG_INDEX[train_id]
    on_object = object_id >= 0
    if bool(on_object.any()):
        by_object = np.array(
            [LIDARSEG_CATEGORY_INDEX.get(c, -1) for c in object_category], dtype=np.int16
        )
        index = by_object[object_id[on_object]]
        labels[on_object] = np.where(index >= 0, index, labels[on_object]).astype(np.uint8)
    return labels


def lidarseg_filename(version: str, sample_data_token: str) -> str:
    """The label file of a sweep, relative to the dataroot (the devkit's layout)."""
    return f"lidarseg/{version}/{sample_data_token}_lidarseg.bin"


def write_lidarseg_bin(path: Path, labels: np.ndarray) -> None:
    """Write ``(p,)`` uint8 labels atomically."""
    atomic_write_bytes(path, np.ascontiguousarray(labels, np.uint8).tobytes())
