"""The pseudo-label cache's readers and writers of depth, semantic and VFM entries.

Writers store each entry in the cache's layout (:mod:`~queryocc_pl.formats.pseudolabel_cache.layout`),
atomically; readers return whole maps (``read_*``) or :class:`~queryocc_pl.formats.pixel_maps.PixelMap`
windows (``open_*``), checked by :mod:`~queryocc_pl.formats.pseudolabel_cache.checks` against the
image's size and the product's value range.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from queryocc_pl.atomic_io import atomic_write_bytes
from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.formats.pixel_maps import (
    PixelMap,
    RasterPixelMap,
    ShuffledPixelMap,
    shuffled_bytes,
)
from queryocc_pl.formats.pseudolabel_cache.checks import (
    PseudoLabelMissingError,
    check_depth_values,
    check_map_shape,
    check_semantic_ids,
)
from queryocc_pl.formats.pseudolabel_cache.layout import CacheFolder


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


class PseudoLabelCache(CacheFolder):
    """Reader and writer of one dataset's pseudo-label cache.

    Args:
        root: the cache folder of one dataset.
        dataset: dataset name recorded in (and checked against) the manifest.
        layout: how depth and semantics are written and read; default: the manifest's (a
            version-1 manifest: ``raster``),
            :data:`~queryocc_pl.formats.pseudolabel_cache.layout.DEFAULT_LAYOUT` for a new cache.
    """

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
        """The depth entry as a :class:`~queryocc_pl.formats.pixel_maps.PixelMap` of float16 metres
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
        """The semantic entry as a :class:`~queryocc_pl.formats.pixel_maps.PixelMap` of uint8 ids (each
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
