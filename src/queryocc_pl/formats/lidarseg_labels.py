"""nuScenes-lidarseg labels on disk: the per-point ``.bin`` reader and the index -> trained-id table.

Below the data stage and the pseudo-label providers (both read lidarseg: the datasets for the
lidar-segmentation evaluation, ``queryocc-prep semantics --provider lidarseg`` for semantic maps).
A label file ``lidarseg/<version>/<lidar_sample_data_token>_lidarseg.bin`` holds one uint8 per
point of the keyframe's LIDAR_TOP sweep, in the sweep's point order; the value is the
``index`` of a row of the lidarseg ``category.json`` (the devkit's
``lidarseg_idx2name_mapping``). Names go through

    category name -> ``classes.LIDARSEG_TO_OCC3D`` -> ``classes.OCC3D_TO_TRAIN``,

so ``others`` / ``other_flat`` (and names missing from the table) have no trained id (-1).
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

import numpy as np
from jaxtyping import Int16, UInt8

from queryocc_pl.classes import LIDARSEG_TO_OCC3D, OCC3D_TO_TRAIN, UNKNOWN_TRAIN_ID

#: The ``index`` of each category in nuScenes-lidarseg's ``category.json`` (v1.0; the devkit's
#: ``lidarseg_idx2name_mapping``): the 32 names of ``LIDARSEG_TO_OCC3D`` in that order.
LIDARSEG_CATEGORY_INDEX: Final[dict[str, int]] = {
    name: index for index, name in enumerate(LIDARSEG_TO_OCC3D)
}


def lidarseg_train_table(idx2name: dict[int, str]) -> Int16[np.ndarray, " 256"]:
    """``(256,)`` int16 table: lidarseg index -> trained id, -1 where none."""
    table = np.full(256, UNKNOWN_TRAIN_ID, dtype=np.int16)
    for index, name in idx2name.items():
        occ3d = LIDARSEG_TO_OCC3D.get(name)
        if occ3d is not None:
            table[int(index)] = OCC3D_TO_TRAIN[occ3d]
    return table


def read_lidarseg_bin(path: Path, num_points: int) -> UInt8[np.ndarray, " p"]:
    """``(p,)`` uint8 lidarseg indices of one sweep of ``num_points`` points.

    Raises:
        FileNotFoundError: the file is missing (naming the dataset layout it belongs to).
        ValueError: naming the file, when its size is not one byte per point.
    """
    if not path.is_file():
        raise FileNotFoundError(
            f"lidarseg labels are missing: {path} (nuScenes-lidarseg goes into the dataroot: "
            "lidarseg/<version>/*_lidarseg.bin and lidarseg.json + its category.json in the "
            "version folder)"
        )
    labels = np.fromfile(path, dtype=np.uint8)
    if labels.size != num_points:
        raise ValueError(
            f"{path}: {labels.size} lidarseg labels for a sweep of {num_points} points "
            "(expected one uint8 per point)"
        )
    return labels
