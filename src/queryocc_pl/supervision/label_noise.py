"""Pseudo-label noise at load time: the supplement's "Pseudo-label noise" ablation on real caches.

The supplement (tab:supmat:pseudo-label-noise) models depth noise as additive Gaussian noise on
the predicted *inverse* depth (std 1e-3, 5e-3, 1e-2 per metre) and semantic noise as randomly
flipping a fraction of the pixel labels (5, 10, 20 %). Here both are wrappers around a
:class:`~queryocc_pl.formats.pixel_maps.PixelMap`, so they apply to whatever reads the pseudo-labels (the
uniform draw by windows, the depth-bin targets and the lidar labelling reading whole maps):

* :class:`NoisyDepthMap`: a pixel with depth ``z`` (finite, > 0) reads ``1 / (1 / z + std * n)``,
  ``n ~ N(0, 1)``; where the perturbed inverse depth is <= ``MIN_INVERSE_DEPTH_PER_M`` (beyond
  10 km, or negative: "past infinity") the pixel has no depth (0), as simtown's generator does.
  Pixels without depth stay without. Values are float32.
* :class:`FlippedLabelMap`: each *known* pixel (a trained id 0..14) is flipped with probability
  ``fraction`` to one of the 14 *other* trained classes, uniformly; unknown (255) stays unknown,
  so ``fraction`` is the share of the labelled pixels that are wrong. The flip is per pixel
  (Bernoulli), so the realised share varies around ``fraction`` by the binomial spread.

Every value is a function of ``(seed, frame, camera, raster pixel index)`` only (splitmix64
hashes, :func:`queryocc_pl.formats.pixel_maps.mix64`), not of a random stream: a pixel read twice in a
sample (by a window and by a whole-map read) has one value, and the draw of *which* pixels are
read is untouched. The builder keys the noise by its per-sample generator's seed
(``torch.Generator.initial_seed``: read, not drawn from, so the same pixels are drawn as without
noise; the datasets seed one generator per sample and epoch, a caller reusing one generator for
many samples gives them one noise), so the noise is fixed for a sample and epoch and drawn anew
for the next (an augmentation-like corruption, as
loading-time noise is; a cache whose labels are wrong the same way every epoch is what simtown's
``--depth-noise`` / ``--label-flip`` write).
"""

from __future__ import annotations

from typing import Final

import numpy as np
from jaxtyping import Float, Float32, Integer, Real, UInt64

from queryocc_pl.classes import NUM_TRAIN_CLASSES
from queryocc_pl.formats.pixel_maps import PixelMap, mix64

#: a perturbed inverse depth at or below this (1/m; 10 km) leaves the pixel without depth
MIN_INVERSE_DEPTH_PER_M: Final[float] = 1e-4
_DEPTH_STREAM: Final[int] = 0x6E6F697365646570  # "noisedep"
_LABEL_STREAM: Final[int] = 0x666C69706C61626C  # "fliplabl"
_GOLDEN: Final[np.uint64] = np.uint64(0x9E3779B97F4A7C15)
_SECOND: Final[np.uint64] = np.uint64(0xD1B54A32D192ED03)
_MASK64: Final[int] = (1 << 64) - 1


def map_key(seed: int, stream: int, frame: int, camera: int) -> int:
    """A 64-bit key of one map's noise: hashed from the sample seed, the kind, frame and camera."""
    key = np.array([(seed ^ stream) & _MASK64], dtype=np.uint64)
    with np.errstate(over="ignore"):
        for part in (frame, camera):
            key = mix64(key + np.uint64(part & _MASK64) * _GOLDEN)
    return int(key[0])


def pixel_hashes(key: int, index: Integer[np.ndarray, "*batch"]) -> UInt64[np.ndarray, "*batch"]:
    """One uint64 hash per raster pixel index of the map keyed ``key``."""
    with np.errstate(over="ignore"):
        return mix64(index.astype(np.uint64) * _GOLDEN + np.uint64(key))


def standard_normal(hashes: UInt64[np.ndarray, "*batch"]) -> Float[np.ndarray, "*batch"]:
    """Box-Muller: one float64 N(0, 1) value per 64-bit hash (two 32-bit uniforms in (0, 1))."""
    hi = (hashes >> np.uint64(32)).astype(np.float64)
    lo = (hashes & np.uint64(0xFFFFFFFF)).astype(np.float64)
    u1 = (hi + 0.5) / 2.0**32
    u2 = (lo + 0.5) / 2.0**32
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


def unit_uniform(hashes: UInt64[np.ndarray, "*batch"]) -> Float[np.ndarray, "*batch"]:
    """One float64 uniform in [0, 1) per 64-bit hash (its top 53 bits)."""
    return (hashes >> np.uint64(11)).astype(np.float64) * 2.0**-53


def noisy_inverse_depth(
    depth_m: Real[np.ndarray, "*batch"],
    index: Integer[np.ndarray, "*batch"],
    std_inv_m: float,
    key: int,
) -> Float32[np.ndarray, "*batch"]:
    """``depth_m`` (any shape, raster indices ``index`` of the same shape) with inverse-depth noise."""
    z = depth_m.astype(np.float64)
    valid = (z > 0) & np.isfinite(z)
    inverse = np.where(valid, 1.0 / np.where(valid, z, 1.0), 0.0)
    inverse = inverse + std_inv_m * standard_normal(pixel_hashes(key, index))
    kept = valid & (inverse > MIN_INVERSE_DEPTH_PER_M)
    noisy = np.where(kept, 1.0 / np.where(kept, inverse, 1.0), 0.0)
    return np.where(valid, noisy, z).astype(np.float32)


def flipped_labels(
    labels: Integer[np.ndarray, "*batch"],
    index: Integer[np.ndarray, "*batch"],
    fraction: float,
    key: int,
) -> Integer[np.ndarray, "*batch"]:
    """``labels`` (trained ids, 255 unknown) with a ``fraction`` of the known ones flipped."""
    hashes = pixel_hashes(key, index)
    known = labels.astype(np.int64)
    known_mask = (known >= 0) & (known < NUM_TRAIN_CLASSES)
    flip = known_mask & (unit_uniform(hashes) < fraction)
    with np.errstate(over="ignore"):
        second = mix64(hashes ^ _SECOND)
    shift = 1 + (second % np.uint64(NUM_TRAIN_CLASSES - 1)).astype(np.int64)  # 1..14
    out = labels.copy()
    out[flip] = ((known[flip] + shift[flip]) % NUM_TRAIN_CLASSES).astype(labels.dtype)
    return out


class _NoisyPixelMap:
    """A :class:`PixelMap` read through :meth:`_noise` of the values and their raster indices:
    the same pixel has the same value whether a window or a whole-map read reaches it."""

    base: PixelMap

    @property
    def hw(self) -> tuple[int, int]:
        return self.base.hw

    def take(self, start: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        index, values = self.base.take(start, count)
        return index, self._noise(values, index)

    def full(self) -> np.ndarray:
        values = self.base.full()
        index = np.arange(values.size, dtype=np.int64).reshape(values.shape)
        return self._noise(values, index)

    def _noise(self, values: np.ndarray, index: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class NoisyDepthMap(_NoisyPixelMap):
    """A depth :class:`PixelMap` read with inverse-depth noise (see the module)."""

    def __init__(self, base: PixelMap, std_inv_m: float, key: int) -> None:
        if not std_inv_m >= 0:
            raise ValueError(f"NoisyDepthMap: std_inv_m must be >= 0, got {std_inv_m}")
        self.base, self.std_inv_m, self.key = base, std_inv_m, key

    def _noise(self, values: np.ndarray, index: np.ndarray) -> np.ndarray:
        return noisy_inverse_depth(values, index, self.std_inv_m, self.key)


class FlippedLabelMap(_NoisyPixelMap):
    """A semantic :class:`PixelMap` read with a ``fraction`` of its known labels flipped."""

    def __init__(self, base: PixelMap, fraction: float, key: int) -> None:
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"FlippedLabelMap: fraction must be in [0, 1], got {fraction}")
        self.base, self.fraction, self.key = base, fraction, key

    def _noise(self, values: np.ndarray, index: np.ndarray) -> np.ndarray:
        return flipped_labels(values, index, self.fraction, self.key)


class PseudoLabelNoise:
    """The noise of one sample: ``inverse_depth_std`` (1/m) and ``label_flip_fraction``,
    keyed by ``seed``; :meth:`depth` and :meth:`labels` wrap one camera's map of one frame."""

    def __init__(self, inverse_depth_std: float, label_flip_fraction: float, seed: int) -> None:
        self.inverse_depth_std = inverse_depth_std
        self.label_flip_fraction = label_flip_fraction
        self.seed = seed

    def depth(self, depth: PixelMap | None, frame: int, camera: int) -> PixelMap | None:
        if depth is None or self.inverse_depth_std <= 0:
            return depth
        key = map_key(self.seed, _DEPTH_STREAM, frame, camera)
        return NoisyDepthMap(depth, self.inverse_depth_std, key)

    def labels(self, semantics: PixelMap | None, frame: int, camera: int) -> PixelMap | None:
        if semantics is None or self.label_flip_fraction <= 0:
            return semantics
        key = map_key(self.seed, _LABEL_STREAM, frame, camera)
        return FlippedLabelMap(semantics, self.label_flip_fraction, key)
