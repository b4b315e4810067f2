"""``queryocc-prep convert``: rewrite a raster pseudo-label cache in the ``shuffled`` layout, in place.

A version-1 cache stores depth as raster ``.npy`` and semantics as PNG, so a training sample has
to read every map whole (~100 MB at nuScenes resolution) to keep 30k pixels per frame. The
``shuffled`` layout (:mod:`queryocc_pl.formats.pseudolabel_cache`) stores the same values in the fixed
pixel order of :mod:`queryocc_pl.formats.pixel_maps`, so a sample reads only its pixels; both layouts give
the same supervision for the same seed.

Resumable and safe to kill at any moment:

1. every raster entry is read (and checked, as training reads it) and its shuffled twin written
   atomically beside it; entries whose twin exists are skipped;
2. only when every entry has its twin is the manifest switched to ``layout: shuffled``
   (atomically, under the manifest lock);
3. then the raster files are removed (``--keep-raster`` keeps them). A rerun after the switch
   only finishes this step. Until step 2 the cache reads as before, so training may go on.
"""

from __future__ import annotations

import concurrent.futures
import os
from collections.abc import Iterator
from typing import Any

import numpy as np
from tqdm import tqdm

from queryocc_pl.atomic_io import atomic_write_bytes
from queryocc_pl.formats.pixel_maps import shuffled_bytes
from queryocc_pl.formats.pseudolabel_cache import SHUFFLED_PRODUCTS, PseudoLabelCache
from queryocc_pl.pseudolabels.images import PrepError


def _convert_entry(root: str, product: str, rel: str) -> bool:
    """Write the shuffled twin of one raster entry; False when it existed already."""
    raster = PseudoLabelCache(root, layout="raster")
    target = PseudoLabelCache(root, layout="shuffled").path(product, rel)
    if target.is_file():
        return False
    if product == "depth":
        values = raster.read_depth(rel).astype(np.float16)  # stored float16: exact round trip
    else:
        values = raster.read_semantics(rel)
    atomic_write_bytes(target, shuffled_bytes(values))
    return True


def convert_cache(
    root: str | os.PathLike[str],
    keep_raster: bool = False,
    workers: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Convert the cache at ``root`` to the shuffled layout (see the module); the counts.

    Raises:
        PrepError: no manifest at ``root``, or an entry that cannot be read (named).
    """
    cache = PseudoLabelCache(root)
    if not cache.manifest_path.is_file():
        raise PrepError(f"{cache.manifest_path}: no pseudo-label manifest (not a cache folder?)")
    if workers < 1:
        raise PrepError(f"--workers must be >= 1, got {workers}")
    converted = skipped = 0
    if cache.layout == "raster":
        todo = [(p, rel) for p in SHUFFLED_PRODUCTS for rel in cache.keys(p, layout="raster")]
        with tqdm(total=len(todo), desc="convert", unit="entry", disable=not progress) as bar:
            for done in _run(todo, str(root), workers):
                converted += done
                skipped += not done
                bar.update()
        with cache.locked():
            cache.set_layout("shuffled")
    removed = 0
    if not keep_raster:
        raster = PseudoLabelCache(root, layout="raster")
        for product in SHUFFLED_PRODUCTS:
            for rel in raster.keys(product):
                raster.path(product, rel).unlink(missing_ok=True)
                removed += 1
    return {
        "layout": "shuffled",
        "converted": converted,
        "skipped": skipped,
        "raster_removed": removed,
        "entries": {p: len(PseudoLabelCache(root).keys(p)) for p in SHUFFLED_PRODUCTS},
    }


def _run(todo: list[tuple[str, str]], root: str, workers: int) -> Iterator[bool]:
    """:func:`_convert_entry` over ``todo``, in this process or ``workers`` processes."""
    try:
        if workers == 1:
            for product, rel in todo:
                yield _convert_entry(root, product, rel)
            return
        with concurrent.futures.ProcessPoolExecutor(workers) as pool:
            futures = [pool.submit(_convert_entry, root, p, rel) for p, rel in todo]
            for future in concurrent.futures.as_completed(futures):
                yield future.result()
    except (ValueError, OSError) as err:
        raise PrepError(f"convert: {err}") from err
