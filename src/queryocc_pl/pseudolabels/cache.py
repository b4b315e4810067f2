"""The on-disk pseudo-label cache: one folder per dataset, keyed by the image's relative path.

Layout (``rel`` is the image path relative to the dataset root, e.g.
``samples/CAM_FRONT/n015-...jpg``); the manifest's ``layout`` says how depth and semantics are
stored (``shuffled``, the default of new caches, since version 2; ``raster``, every version-1
cache)::

    <root>/manifest.json                      format, version, layout, dataset, one entry per product
    <root>/depth/<rel>.shuffled.npy           float16 (h, w) metric z-depth in metres, 0 = no depth,
                                              stored in pixel order (queryocc_pl.pixel_maps)
    <root>/semantics/<rel>.shuffled.npy       uint8 (h, w) trained class id 0..14, 255 = unknown,
                                              stored in pixel order
    <root>/vfm/<rel>.npy                      float16 (h, w, d) VFM features (e.g. PCA-16 DINOv3)

    raster layout:  depth/<rel>.npy (float16, raster order), semantics/<rel>.png (lossless PNG)

The ``shuffled`` layout exists for the training access pattern: a sample draws ~30k of a frame's
~8.6M pixels, and a window of the pixel order is a uniform random pixel set read with one
``pread`` (:class:`queryocc_pl.pixel_maps.ShuffledPixelMap`), so a sample reads ~1 MB of pseudo-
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
import io
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np

from queryocc_pl.atomic_io import atomic_write_bytes as atomic_write_bytes
from queryocc_pl.atomic_io import remove_stale_temps
from queryocc_pl.classes import NUM_TRAIN_CLASSES

# Re-exported (``as``): the pseudo-label providers import the atomic writer from here.
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.pixel_maps import (
    SHUFFLED_SUFFIX,
    PixelMap,
    RasterPixelMap,
    ShuffledPixelMap,
    shuffled_bytes,
)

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


def product_suffix(product: str, layout: str) -> str:
    """The file suffix of ``product`` entries in ``layout``."""
    if product in SHUFFLED_PRODUCTS and layout == "shuffled":
        return SHUFFLED_SUFFIX
    return PRODUCTS[product]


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


class _Checked:
    """A shuffled entry whose reads are checked: ``check_window`` on every window, ``check_full``
    on the whole map (the checks name the file)."""

    def __init__(self, pixels: ShuffledPixelMap, check_window: Any, check_full: Any) -> None:
        self.pixels = pixels
        self._check_window = check_window
        self._check_full = check_full

    @property
    def hw(self) -> tuple[int, int]:
        return self.pixels.hw

    def take(self, start: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        index, values = self.pixels.take(start, count)
        if self._check_window is not None:
            self._check_window(self.pixels.path, values)
        return index, values

    def full(self) -> np.ndarray:
        values = self.pixels.full()
        self._check_full(self.pixels.path, values)
        return values


class PseudoLabelMissingError(InputFileMissingError):
    """A pseudo-label entry that the configuration needs is not in the cache."""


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


class PseudoLabelCache:
    """Reader and writer of one dataset's pseudo-label cache.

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
        if layout is not None and layout not in LAYOUTS:
            raise ValueError(f"pseudo-label cache layout must be one of {LAYOUTS}, got {layout!r}")
        self._layout = layout

    @property
    def layout(self) -> str:
        """``shuffled`` or ``raster`` (read from the manifest once)."""
        if self._layout is None:
            manifest = self.manifest()
            layout = manifest.get("layout", "raster" if manifest.get("version", 1) < 2 else None)
            if layout not in LAYOUTS:
                raise ValueError(f"{self.manifest_path}: layout {layout!r} is not one of {LAYOUTS}")
            self._layout = layout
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
        if layout not in LAYOUTS:
            raise ValueError(f"pseudo-label cache layout must be one of {LAYOUTS}, got {layout!r}")
        self._layout = layout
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

    # ------------------------------------------------------------------ writers
    def write_depth(self, rel: str, depth_m: np.ndarray) -> None:
        """Store a ``(h, w)`` metric depth map (metres, 0 or non-finite = none) as float16."""
        if depth_m.ndim != 2:
            raise ValueError(f"depth for {rel!r}: expected (h, w), got shape {depth_m.shape}")
        clean = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0).astype(np.float16)
        if self.layout == "shuffled":
            atomic_write_bytes(self.path("depth", rel), shuffled_bytes(clean))
        else:
            self._write_npy(self.path("depth", rel), clean)

    def write_semantics(self, rel: str, labels: np.ndarray) -> None:
        """Store a ``(h, w)`` uint8 map of trained ids (255 = unknown) as a lossless PNG."""
        if labels.ndim != 2 or labels.dtype != np.uint8:
            raise ValueError(
                f"semantics for {rel!r}: expected uint8 (h, w), got {labels.dtype} {labels.shape}"
            )
        if self.layout == "shuffled":
            atomic_write_bytes(self.path("semantics", rel), shuffled_bytes(labels))
            return
        ok, encoded = cv2.imencode(".png", labels)
        if not ok:
            raise RuntimeError(f"semantics for {rel!r}: PNG encoding failed")
        atomic_write_bytes(self.path("semantics", rel), encoded.tobytes())

    def write_vfm(self, rel: str, features: np.ndarray) -> None:
        """Store ``(h, w, d)`` VFM features as float16."""
        if features.ndim != 3:
            raise ValueError(f"vfm for {rel!r}: expected (h, w, d), got shape {features.shape}")
        self._write_npy(self.path("vfm", rel), features.astype(np.float16))

    def _write_npy(self, path: Path, array: np.ndarray) -> None:
        buffer = io.BytesIO()
        np.save(buffer, array, allow_pickle=False)
        atomic_write_bytes(path, buffer.getvalue())

    # ------------------------------------------------------------------ readers
    def read_depth(self, rel: str, image_hw: tuple[int, int] | None = None) -> np.ndarray:
        """``(h, w)`` float32 metric depth in metres (0 = none).

        Args:
            rel: the image's cache key.
            image_hw: the image's ``(h, w)``; when given the map's shape is checked against it.

        Raises:
            PseudoLabelMissingError: the entry does not exist.
            ValueError: naming the file, for an entry that is not a 2-D map (of the image's
                aspect) or holds no finite value (``write_depth`` stores none = 0, never NaN).
        """
        if self.layout == "shuffled":
            pixels = self._open_shuffled("depth", rel, image_hw)
            path, depth = pixels.path, pixels.full()
        else:
            path, depth = self._read_map("depth", rel, 2, "a (h, w) float16 map", image_hw)
        depth = depth.astype(np.float32)
        check_depth_values(path, depth)
        return depth

    def read_semantics(self, rel: str, image_hw: tuple[int, int] | None = None) -> np.ndarray:
        """``(h, w)`` uint8 trained ids, 255 = unknown.

        Raises:
            PseudoLabelMissingError: the entry does not exist.
            ValueError: naming the PNG, for a file that is not a single-channel 8-bit map (of
                the image's aspect, with ``image_hw``) or holds an id outside 0..14 and 255.
        """
        if self.layout == "shuffled":
            return self.open_semantics(rel, image_hw).full()
        path = self._existing("semantics", rel)
        labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if labels is None or labels.ndim != 2 or labels.dtype != np.uint8:
            raise QueryOccInputError(f"{path}: not a single-channel 8-bit PNG label map")
        check_map_shape(path, "semantics", labels.shape, image_hw)
        check_semantic_ids(path, labels)
        return labels

    def open_depth(self, rel: str, image_hw: tuple[int, int] | None = None) -> PixelMap:
        """The depth entry as a :class:`~queryocc_pl.pixel_maps.PixelMap` of float16 metres
        (0 = none): windows of a shuffled entry read only their pixels; a raster entry is read
        (and checked) whole, as :meth:`read_depth` does.

        Raises:
            PseudoLabelMissingError, ValueError: as :meth:`read_depth` (a shuffled entry is
                checked for its header, size and shape here; its values when read).
        """
        if self.layout == "shuffled":
            pixels = self._open_shuffled("depth", rel, image_hw)
            return _Checked(pixels, None, check_depth_values)
        return RasterPixelMap(self.read_depth(rel, image_hw))

    def open_semantics(self, rel: str, image_hw: tuple[int, int] | None = None) -> PixelMap:
        """The semantic entry as a :class:`~queryocc_pl.pixel_maps.PixelMap` of uint8 ids (each
        read checked for foreign ids), like :meth:`open_depth`."""
        if self.layout == "shuffled":
            pixels = self._open_shuffled("semantics", rel, image_hw)
            return _Checked(pixels, check_semantic_ids, check_semantic_ids)
        return RasterPixelMap(self.read_semantics(rel, image_hw))

    def _open_shuffled(
        self, product: str, rel: str, image_hw: tuple[int, int] | None
    ) -> ShuffledPixelMap:
        path = self._existing(product, rel)
        pixels = ShuffledPixelMap(path, what=f"{product} entry")
        wanted = np.float16 if product == "depth" else np.uint8
        if pixels.dtype != wanted:
            raise QueryOccInputError(
                f"{path}: {product} entry is {pixels.dtype}; expected {np.dtype(wanted)}"
            )
        check_map_shape(path, product, pixels.hw, image_hw)
        return pixels

    def read_vfm(self, rel: str, image_hw: tuple[int, int] | None = None) -> np.ndarray:
        """``(h, w, d)`` float32 VFM features (shape checked against ``image_hw`` when given)."""
        _, features = self._read_map("vfm", rel, 3, "(h, w, d) features", image_hw)
        return features.astype(np.float32)

    def _read_map(
        self, product: str, rel: str, ndim: int, expected: str, image_hw: tuple[int, int] | None
    ) -> tuple[Path, np.ndarray]:
        """The ``.npy`` entry of ``product`` (``ndim`` dimensions, described by ``expected`` in
        the error), its shape checked against ``image_hw``; and its path."""
        path = self.path(product, rel)
        array = self._read_npy(product, rel)
        if array.ndim != ndim:
            raise QueryOccInputError(
                f"{path}: {product} entry has shape {array.shape}; expected {expected}"
            )
        check_map_shape(path, product, array.shape, image_hw)
        return path, array

    def _existing(self, product: str, rel: str) -> Path:
        path = self.path(product, rel)
        if not path.is_file():
            raise PseudoLabelMissingError(
                f"pseudo-label {product} for image {rel!r} is missing: expected {path} "
                f"(run `queryocc-prep {product}` for this dataset)"
            )
        return path

    def _read_npy(self, product: str, rel: str) -> np.ndarray:
        path = self._existing(product, rel)
        try:
            return np.load(path, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise QueryOccInputError(f"{path}: corrupt {product} entry ({err})") from err
