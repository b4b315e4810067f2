"""The pseudo-label cache's layout and manifest: one folder per dataset, keyed by the image's
relative path.

Layout (``rel`` is the image path relative to the dataset root, e.g.
``samples/CAM_FRONT/n015-...jpg``); the manifest's ``layout`` says how depth and semantics are
stored (``shuffled``, the default of new caches, since version 2; ``raster``, every version-1
cache)::

    <root>/manifest.json                      format, version, layout, dataset, one entry per product
    <root>/depth/<rel>.shuffled.npy           float16 (h, w) metric z-depth in metres, 0 = no depth,
                                              stored in pixel order (queryocc_pl.formats.pixel_maps)
    <root>/semantics/<rel>.shuffled.npy       uint8 (h, w) trained class id 0..14, 255 = unknown,
                                              stored in pixel order
    <root>/vfm/<rel>.npy                      float16 (h, w, d) VFM features (e.g. PCA-16 DINOv3)

    raster layout:  depth/<rel>.npy (float16, raster order), semantics/<rel>.png (lossless PNG)

The ``shuffled`` layout exists for the training access pattern: a sample draws ~30k of a frame's
~8.6M pixels, and a window of the pixel order is a uniform random pixel set read with one
``pread`` (:class:`queryocc_pl.formats.pixel_maps.ShuffledPixelMap`), so a sample reads ~1 MB of pseudo-
labels instead of ~100 MB. ``queryocc-prep convert`` rewrites a raster cache in place (resumable);
both layouts give the same windows, hence the same supervision, for the same seed.

A product may be stored at a lower resolution than its image; readers return the stored array
and consumers scale intrinsics by ``stored / image`` size. Given the image size, readers check
that the stored map is the image scaled by one factor (each side rounded), so a transposed or
foreign map fails with its path named instead of lifting points to the wrong pixels.

Every write is atomic (temp file in the same folder, fsync, then ``os.replace``; files get mode
``0o666 & ~umask``, see :mod:`queryocc_pl.atomic_io`), so a killed job never leaves a truncated
entry, and a rerun can skip entries that exist.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final

from queryocc_pl.atomic_io import atomic_write_bytes, remove_stale_temps
from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.formats.pixel_maps import SHUFFLED_SUFFIX

CACHE_FORMAT: Final[str] = "queryocc-pseudolabels"
#: 2 added the manifest's ``layout`` (and the ``shuffled`` layout)
CACHE_VERSION: Final[int] = 2
UNKNOWN_SEMANTIC: Final[int] = 255
#: product -> file suffix in the raster layout (version 1)
PRODUCTS: Final[dict[str, str]] = {"depth": ".npy", "semantics": ".png", "vfm": ".npy"}
LAYOUTS: Final[tuple[str, ...]] = ("shuffled", "raster")
#: the layout of a cache without a manifest (a new one)
DEFAULT_LAYOUT: Final[str] = "shuffled"
#: the products the layout applies to (VFM maps are small and always read whole)
SHUFFLED_PRODUCTS: Final[tuple[str, ...]] = ("depth", "semantics")


def check_layout(layout: object, where: str = "pseudo-label cache layout") -> str:
    """``layout`` if it is one of :data:`LAYOUTS`; else raise
    :class:`~queryocc_pl.errors.QueryOccInputError` (a ``ValueError``) naming ``where`` (the
    argument, or the manifest that holds the value)."""
    if layout not in LAYOUTS:
        raise QueryOccInputError(f"{where} must be one of {LAYOUTS}, got {layout!r}")
    return str(layout)


def product_suffix(product: str, layout: str) -> str:
    """The file suffix of ``product`` entries in ``layout``."""
    if product in SHUFFLED_PRODUCTS and layout == "shuffled":
        return SHUFFLED_SUFFIX
    return PRODUCTS[product]


class CacheFolder:
    """One dataset's pseudo-label cache folder: its entry paths and its manifest.

    :class:`~queryocc_pl.formats.pseudolabel_cache.entries.PseudoLabelCache` adds the entries' readers
    and writers.

    Args:
        root: the cache folder of one dataset.
        dataset: dataset name recorded in (and checked against) the manifest.
        layout: how depth and semantics are written and read; default: the manifest's (a
            version-1 manifest: ``raster``), :data:`DEFAULT_LAYOUT` for a new cache.
    """

    def __init__(
        self, root: str | os.PathLike[str], dataset: str | None = None, layout: str | None = None
    ) -> None:
        self.root = Path(root)
        self.dataset = dataset
        self._layout = None if layout is None else check_layout(layout)

    @property
    def layout(self) -> str:
        """``shuffled`` or ``raster`` (read from the manifest once)."""
        if self._layout is None:
            manifest = self.manifest()
            layout = manifest.get("layout", "raster" if manifest.get("version", 1) < 2 else None)
            self._layout = check_layout(layout, f"{self.manifest_path}: layout")
        return self._layout

    # ------------------------------------------------------------------ paths and manifest
    def path(self, product: str, rel: str) -> Path:
        if product not in PRODUCTS:
            raise ValueError(
                f"unknown pseudo-label product {product!r}; expected one of {sorted(PRODUCTS)}"
            )
        rel_path = Path(rel)
        if rel_path.is_absolute() or ".." in rel_path.parts:
            raise ValueError(f"pseudo-label key must be a relative image path, got {rel!r}")
        return self.root / product / (rel + product_suffix(product, self.layout))

    def keys(self, product: str, layout: str | None = None) -> list[str]:
        """The image keys of every finished ``product`` entry stored in ``layout`` (default the
        cache's), sorted; temp files and the other layout's entries are not counted."""
        layout = self.layout if layout is None else layout
        folder = self.root / product
        if not folder.is_dir():
            return []
        suffix = product_suffix(product, layout)
        # a longer suffix ending in ours is another layout's entry (.shuffled.npy vs .npy)
        other = {product_suffix(product, x) for x in LAYOUTS}
        other = {o for o in other if len(o) > len(suffix) and o.endswith(suffix)}
        return sorted(
            str(p.relative_to(folder))[: -len(suffix)]
            for p in folder.rglob(f"*{suffix}")
            if not p.name.startswith(".") and not any(p.name.endswith(o) for o in other)
        )

    def has(self, product: str, rel: str) -> bool:
        return self.path(product, rel).is_file()

    @property
    def manifest_path(self) -> Path:
        return self.root / "manifest.json"

    def manifest(self) -> dict[str, Any]:
        """The manifest, or an empty one for a new cache; a foreign or newer file raises."""
        if not self.manifest_path.is_file():
            return {
                "format": CACHE_FORMAT,
                "version": CACHE_VERSION,
                "layout": self._layout or DEFAULT_LAYOUT,
                "dataset": self.dataset,
                "products": {},
            }
        try:
            manifest = json.loads(self.manifest_path.read_text())
        except json.JSONDecodeError as err:
            raise QueryOccInputError(f"{self.manifest_path}: not valid JSON ({err})") from err
        if manifest.get("format") != CACHE_FORMAT or manifest.get("version", 0) > CACHE_VERSION:
            raise QueryOccInputError(
                f"{self.manifest_path}: not a {CACHE_FORMAT} v<={CACHE_VERSION} manifest "
                f"(format={manifest.get('format')!r}, version={manifest.get('version')!r})"
            )
        if self.dataset is not None and manifest.get("dataset") not in (None, self.dataset):
            raise QueryOccInputError(
                f"{self.manifest_path}: cache is for dataset {manifest.get('dataset')!r}, not {self.dataset!r}"
            )
        return manifest

    @property
    def lock_path(self) -> Path:
        """The lock file of concurrent writers of the manifest (sharded ``queryocc-prep``)."""
        return self.root / ".manifest.lock"

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Hold the manifest lock (``flock`` on :attr:`lock_path`; blocks while another process
        holds it), so that a read-modify-write of the manifest by several processes writing the
        same cache loses nothing. Re-entrant within this object."""
        if getattr(self, "_lock_depth", 0):
            self._lock_depth += 1
            try:
                yield
            finally:
                self._lock_depth -= 1
            return
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            self._lock_depth = 1
            try:
                yield
            finally:
                self._lock_depth = 0
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def products(self) -> set[str]:
        """Products recorded in the manifest."""
        return set(self.manifest().get("products", {}))

    def record(
        self,
        product: str,
        provider: str,
        parameters: dict[str, Any],
        count: int,
        extra: dict[str, Any] | None = None,
    ) -> None:
        """Record (atomically) which provider made ``product`` and how many entries it holds.

        ``extra`` adds fields to the product's entry (e.g. provider ``version``, ``complete``).
        """
        manifest = self.manifest()
        manifest["version"] = CACHE_VERSION
        manifest["layout"] = self.layout
        manifest["products"][product] = {
            **(extra or {}),
            "provider": provider,
            "parameters": parameters,
            "count": int(count),
        }
        self._write_manifest(manifest)

    def set_layout(self, layout: str) -> None:
        """Record (atomically) that every depth and semantics entry is now stored in ``layout``
        (``queryocc-prep convert``; call under :meth:`locked`)."""
        self._layout = check_layout(layout)
        manifest = self.manifest()
        manifest["version"] = CACHE_VERSION
        manifest["layout"] = layout
        self._write_manifest(manifest)

    def _write_manifest(self, manifest: dict[str, Any]) -> None:
        """Write the manifest atomically. Its writers are serialised (one process, or
        :meth:`locked` for shards), so a temp file of an earlier manifest write found now is a
        killed writer's leftover and goes first."""
        remove_stale_temps(self.manifest_path)
        atomic_write_bytes(
            self.manifest_path, json.dumps(manifest, indent=2, sort_keys=True).encode()
        )
