"""Pseudo-label noise of the simtown cache: depth noise on inverse depth, label flips.

Both draw from the scene's noise generator (``STREAM_NOISE`` of :func:`simtown.config.scene_rng`)
in the order the scene's cameras are rendered.
"""

from __future__ import annotations

import numpy as np

from queryocc_pl.classes import NUM_TRAIN_CLASSES
from simtown.raycast import UNKNOWN_ID


def noisy_depth(depth_m: np.ndarray, sigma_inv_m: float, rng: np.random.Generator) -> np.ndarray:
    """Additive Gaussian noise of std ``sigma_inv_m`` (1/m) on inverse depth (paper, supp.).

    Pixels without depth stay 0; a perturbed inverse depth <= 1e-4 (beyond 10 km) becomes 0.
    """
    if sigma_inv_m <= 0:
        return depth_m
    valid = depth_m > 0
    inverse = np.where(valid, 1.0 / np.where(valid, depth_m, 1.0), 0.0)
    inverse = inverse + rng.normal(0.0, sigma_inv_m, depth_m.shape)
    ok = valid & (inverse > 1e-4)
    return np.where(ok, 1.0 / np.where(ok, inverse, 1.0), 0.0).astype(np.float32)


def flip_labels(labels: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Relabel a ``fraction`` of the known pixels (!= 255) to a different random trained class."""
    if fraction <= 0:
        return labels
    out = labels.copy()
    known = np.flatnonzero(out.reshape(-1) != UNKNOWN_ID)
    n_flip = round(fraction * len(known))
    chosen = rng.choice(known, size=n_flip, replace=False)
    flat = out.reshape(-1)
    shift = rng.integers(1, NUM_TRAIN_CLASSES, size=n_flip)
    flat[chosen] = ((flat[chosen].astype(np.int64) + shift) % NUM_TRAIN_CLASSES).astype(np.uint8)
    return out
