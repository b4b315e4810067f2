"""Class frequencies of a cache's semantics (``queryocc-prep frequencies``).

Counts every labelled pixel (255 = unknown is counted apart) of every semantics entry of a
cache, and gives the percentages and the log-frequency loss weights
(``supervision.log_frequency_weights``) they imply, next to the supplement's table of the chosen
``source`` (``pseudo`` or ``lidar``) for comparison: a cache whose distribution is far from the
paper's is a sign of a wrong prompt vocabulary, class mapping or camera order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Int

from queryocc_pl.classes import NUM_TRAIN_CLASSES, TRAIN_CLASS_NAMES, class_frequencies
from queryocc_pl.formats.pseudolabel_cache import UNKNOWN_SEMANTIC, PseudoLabelCache
from queryocc_pl.pseudolabels.images import PrepError
from queryocc_pl.supervision.class_weights import log_frequency_weights


def semantic_keys(cache: PseudoLabelCache) -> list[str]:
    """Relative image paths of every semantics entry, sorted."""
    return cache.keys("semantics")


def count_labels(labels: np.ndarray) -> tuple[Int[np.ndarray, " 15"], int]:
    """Per-class pixel counts ``(15,)`` of one map, and its unknown (255) count.

    Raises:
        ValueError: a value that is neither a trained id nor 255.
    """
    counts = np.bincount(labels.ravel(), minlength=256)
    bad = np.flatnonzero(counts[NUM_TRAIN_CLASSES:UNKNOWN_SEMANTIC])
    if bad.size:
        raise ValueError(
            f"label values {(bad + NUM_TRAIN_CLASSES).tolist()} are not trained ids 0..14 or 255"
        )
    return counts[:NUM_TRAIN_CLASSES].astype(np.int64), int(counts[UNKNOWN_SEMANTIC])


def cache_frequencies(cache_root: str | Path, source: str = "pseudo") -> dict[str, Any]:
    """Counts, percentages and log-frequency weights of a cache's semantics.

    Raises:
        PrepError: the cache holds no semantics, or an entry is not a label map.
    """
    cache = PseudoLabelCache(cache_root)
    keys = semantic_keys(cache)
    if not keys:
        raise PrepError(
            f"{cache.root / 'semantics'}: no semantics entries (run `queryocc-prep semantics`)"
        )
    reference = dict(zip(TRAIN_CLASS_NAMES, class_frequencies(source), strict=True))
    totals = np.zeros(NUM_TRAIN_CLASSES, dtype=np.int64)
    unknown = 0
    for key in keys:
        try:
            labels = cache.read_semantics(key)  # its errors name the PNG
        except ValueError as err:
            raise PrepError(str(err)) from err
        try:
            counts, n_unknown = count_labels(labels)
        except ValueError as err:
            raise PrepError(f"{cache.path('semantics', key)}: {err}") from err
        totals += counts
        unknown += n_unknown
    labelled = int(totals.sum())
    if labelled == 0:
        raise PrepError(f"{cache.root}: every semantics pixel is unknown (255)")
    percent = totals / labelled * 100.0
    weights = log_frequency_weights(totals.astype(float).tolist())
    return {
        "cache": str(cache.root),
        "images": len(keys),
        "labelled_pixels": labelled,
        "unknown_pixels": unknown,
        "counts": dict(zip(TRAIN_CLASS_NAMES, totals.tolist(), strict=True)),
        "percent": {n: round(float(p), 4) for n, p in zip(TRAIN_CLASS_NAMES, percent, strict=True)},
        "weights": {n: round(float(w), 6) for n, w in zip(TRAIN_CLASS_NAMES, weights, strict=True)},
        "reference_source": source,
        "reference_percent": reference,
    }
