"""Per-pixel maps read in one fixed pseudo-random pixel order: the supervision's access pattern.

Training draws ~30k of the ~8.6M pseudo-labelled pixels of a nuScenes frame (6 cameras x
1600x900), uniformly and anew each epoch. Reading whole maps to keep 0.3 % of them made the
data pipeline, not the network, set the training time. So every map of ``h x w`` pixels is
addressed through one fixed permutation of its pixels, :func:`pixel_order` (``order[j]`` is the
raster index ``row * w + col`` of element ``j``), and a draw is a *window* of that order: ``count``
consecutive elements from a random ``start``, cyclic. Because the order is pseudo-random and the
start is drawn per sample, a window is a uniform random set of pixels, different every epoch.

Two implementations of the same :class:`PixelMap` interface give identical windows:

* :class:`RasterPixelMap`: an ``(h, w)`` array in memory (a raster cache entry, or any caller's
  map); a window gathers ``array.flat[order[start:start + count]]``.
* :class:`ShuffledPixelMap`: a ``.shuffled.npy`` file whose elements are *stored* in that order
  (the pseudo-label cache's ``shuffled`` layout), so a window is one or two contiguous ``pread``
  calls of ``count`` elements: bytes read scale with the pixels drawn, not the map size.
  The file is a standard ``.npy`` of shape ``(h, w)`` (the map's size) whose data is the
  permuted map; :func:`shuffled_bytes` writes it, :meth:`ShuffledPixelMap.full` undoes it.

The order depends only on ``h * w`` (a splitmix64 hash of each index, sorted), not on a library's
random stream, so files written today read the same with any numpy.
"""

from __future__ import annotations

import functools
import io
import os
from pathlib import Path
from typing import Final, Protocol, runtime_checkable

import numpy as np

from queryocc_pl.errors import QueryOccInputError

#: file suffix of a map stored in pixel order
SHUFFLED_SUFFIX: Final[str] = ".shuffled.npy"
_SALT: Final[np.uint64] = np.uint64(0x9E3779B97F4A7C15)


def mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijective hash of uint64 (wrapping arithmetic)."""
    x = x ^ (x >> np.uint64(30))
    x = x * np.uint64(0xBF58476D1CE4E5B9)
    x = x ^ (x >> np.uint64(27))
    x = x * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@functools.lru_cache(maxsize=16)
def pixel_order(n_pixels: int) -> np.ndarray:
    """The fixed pseudo-random order of ``n_pixels`` pixels: a read-only int64 permutation of
    ``0..n_pixels-1`` (cached per size; ~0.25 s once for a 1600x900 map; int64 because numpy
    indexes with intp: int32 indices cost a conversion on every use)."""
    if n_pixels < 1:
        raise ValueError(f"pixel_order: expected at least one pixel, got {n_pixels}")
    with np.errstate(over="ignore"):
        keys = mix64(np.arange(n_pixels, dtype=np.uint64) + _SALT)
    order = np.argsort(keys, kind="stable")
    order.flags.writeable = False
    return order


def window(n_pixels: int, start: int, count: int) -> np.ndarray:
    """Raster indices of the elements ``start .. start + count - 1`` (cyclic) of the order."""
    if not 0 <= count <= n_pixels:
        raise ValueError(f"window: count {count} outside 0..{n_pixels}")
    order = pixel_order(n_pixels)
    start %= n_pixels
    end = start + count
    if end <= n_pixels:
        return order[start:end]
    return np.concatenate([order[start:], order[: end - n_pixels]])


@runtime_checkable
class PixelMap(Protocol):
    """A per-pixel map (depth, semantic ids, ...) read by windows of :func:`pixel_order`."""

    @property
    def hw(self) -> tuple[int, int]:
        """``(h, w)`` of the map."""
        ...

    def take(self, start: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Raster indices and values of the window ``start .. start + count - 1`` (cyclic)."""
        ...

    def full(self) -> np.ndarray:
        """The whole ``(h, w)`` map in raster order."""
        ...


class RasterPixelMap:
    """A :class:`PixelMap` over an ``(h, w)`` array in memory."""

    def __init__(self, array: np.ndarray) -> None:
        if array.ndim != 2:
            raise ValueError(f"RasterPixelMap: expected an (h, w) map, got shape {array.shape}")
        self.array = array
        self._flat = array.reshape(-1)

    @property
    def hw(self) -> tuple[int, int]:
        return int(self.array.shape[0]), int(self.array.shape[1])

    def take(self, start: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        index = window(self._flat.shape[0], start, count)
        return index, self._flat[index]

    def full(self) -> np.ndarray:
        return self.array


def shuffled_bytes(array: np.ndarray) -> bytes:
    """The ``.npy`` bytes of an ``(h, w)`` map stored in :func:`pixel_order` (shape ``(h, w)``)."""
    if array.ndim != 2:
        raise ValueError(f"shuffled_bytes: expected an (h, w) map, got shape {array.shape}")
    permuted = np.ascontiguousarray(array).reshape(-1)[pixel_order(array.size)]
    buffer = io.BytesIO()
    np.save(buffer, permuted.reshape(array.shape), allow_pickle=False)
    return buffer.getvalue()


class ShuffledPixelMap:
    """A :class:`PixelMap` over a ``.shuffled.npy`` file, read by windows (``os.pread``).

    The header is parsed and the file size checked on construction, so a truncated or foreign
    file fails here, naming its path.

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the file, for one that is not a 2-D C-order ``.npy`` of its size.
    """

    def __init__(self, path: str | os.PathLike[str], what: str = "map") -> None:
        self.path = Path(path)
        with open(self.path, "rb") as handle:
            try:
                version = np.lib.format.read_magic(handle)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(handle)
                else:
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(handle)
            except ValueError as err:
                raise QueryOccInputError(
                    f"{self.path}: corrupt {what} (not a .npy file: {err})"
                ) from err
            self._offset = handle.tell()
            size = os.fstat(handle.fileno()).st_size
        if len(shape) != 2 or fortran or dtype.hasobject or min(shape, default=0) < 1:
            raise QueryOccInputError(
                f"{self.path}: {what} has shape {shape}; expected a (h, w) map in pixel order"
                f"{' (got Fortran order)' if fortran else ''}"
            )
        self.dtype = np.dtype(dtype)
        self._shape = (int(shape[0]), int(shape[1]))
        self.n_pixels = self._shape[0] * self._shape[1]
        expected = self._offset + self.n_pixels * self.dtype.itemsize
        if size != expected:
            raise QueryOccInputError(
                f"{self.path}: corrupt {what}: {size} bytes, expected {expected} for a {shape} "
                f"{dtype} map (truncated? rewrite it with queryocc-prep)"
            )

    @property
    def hw(self) -> tuple[int, int]:
        return self._shape

    def _read(self, fd: int, first: int, count: int) -> np.ndarray:
        nbytes = count * self.dtype.itemsize
        data = os.pread(fd, nbytes, self._offset + first * self.dtype.itemsize)
        if len(data) != nbytes:
            raise QueryOccInputError(f"{self.path}: short read ({len(data)} of {nbytes} bytes)")
        return np.frombuffer(data, dtype=self.dtype)

    def elements(self, start: int, count: int) -> np.ndarray:
        """The stored values of the window ``start .. start + count - 1`` (cyclic)."""
        n = self.n_pixels
        if not 0 <= count <= n:
            raise ValueError(f"{self.path}: window of {count} outside 0..{n}")
        start %= n
        fd = os.open(self.path, os.O_RDONLY)
        try:
            if start + count <= n:
                return self._read(fd, start, count)
            head = self._read(fd, start, n - start)
            return np.concatenate([head, self._read(fd, 0, start + count - n)])
        finally:
            os.close(fd)

    def take(self, start: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        return window(self.n_pixels, start, count), self.elements(start, count)

    def full(self) -> np.ndarray:
        raster = np.empty(self.n_pixels, dtype=self.dtype)
        raster[pixel_order(self.n_pixels)] = self.elements(0, self.n_pixels)
        return raster.reshape(self._shape)
