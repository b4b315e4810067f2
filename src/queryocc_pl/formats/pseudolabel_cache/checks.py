"""Checks of stored pseudo-label entries: each names the file it refuses."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from queryocc_pl.classes import NUM_TRAIN_CLASSES
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.formats.pseudolabel_cache.layout import UNKNOWN_SEMANTIC


class PseudoLabelMissingError(InputFileMissingError):
    """A pseudo-label entry that the configuration needs is not in the cache."""


def check_semantic_ids(path: Path, labels: np.ndarray) -> None:
    """Raise (naming ``path``) unless ``labels`` holds only trained ids 0..14 and 255."""
    bad = (labels >= NUM_TRAIN_CLASSES) & (labels != UNKNOWN_SEMANTIC)
    if bad.any():
        ids = np.unique(labels[bad])
        raise QueryOccInputError(
            f"{path}: holds class id(s) {ids[:8].tolist()}; expected trained ids "
            f"0..{NUM_TRAIN_CLASSES - 1} or {UNKNOWN_SEMANTIC} (unknown)"
        )


def check_depth_values(path: Path, depth: np.ndarray) -> None:
    """Raise (naming ``path``) for a whole depth map without one finite value (``write_depth``
    stores none as 0, never NaN: such a file is foreign or corrupt)."""
    if depth.dtype == np.float16:  # the exponent bits of inf / NaN are all set: 4x faster
        finite = ((depth.view(np.uint16) & 0x7C00) != 0x7C00).any()
    else:
        finite = np.isfinite(depth).any()
    if not finite:
        raise QueryOccInputError(
            f"{path}: depth entry {depth.shape} holds no finite value (all NaN/inf); "
            "expected metres with 0 = no depth"
        )


def check_map_shape(
    path: Path, product: str, shape: tuple[int, ...], image_hw: tuple[int, int] | None
) -> None:
    """Raise unless ``shape[:2]`` is a non-empty ``(h, w)`` map of an ``image_hw`` image.

    A stored map is its image scaled by one factor ``s`` with each side rounded
    (``pseudolabels.images.scaled_size``), so ``|h_map * w - w_map * h| <= (w + h) / 2``.

    Raises:
        ValueError: naming ``path``, the expected and the stored shape.
    """
    if len(shape) < 2 or shape[0] < 1 or shape[1] < 1:
        raise QueryOccInputError(
            f"{path}: {product} entry has shape {shape}; expected a (h, w) map"
        )
    if image_hw is None or image_hw[0] < 1 or image_hw[1] < 1:
        return
    h_map, w_map = int(shape[0]), int(shape[1])
    h_img, w_img = image_hw
    if abs(h_map * w_img - w_map * h_img) > 0.5 * (w_img + h_img):
        raise QueryOccInputError(
            f"{path}: {product} entry is {h_map}x{w_map} (h x w) but its image is "
            f"{h_img}x{w_img}; expected the image size or a uniform downscale of it "
            "(a transposed or foreign map?)"
        )
