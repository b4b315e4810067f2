"""Reading per-pixel labels and features at sub-pixel image positions, at any map resolution.

Pseudo-label products may be stored at a lower resolution than the image they describe
(``formats.pseudolabel_cache``); both helpers take pixel positions in a *reference* resolution
``ref_hw`` (the image, or the depth map a point was lifted from) and rescale them to the map's
own resolution, so callers never rescale by hand. Pixel convention as in ``geometry.pinhole``:
pixel ``(i, j)`` covers ``[j, j+1) x [i, i+1)`` and its centre is ``(j + 0.5, i + 0.5)``.
"""

from __future__ import annotations

from typing import Final, Literal

import numpy as np
import torch
import torch.nn.functional as F
from jaxtyping import Float, Int
from torch import Tensor

from queryocc_pl.classes import NUM_TRAIN_CLASSES, UNKNOWN_TRAIN_ID

#: Value of an unknown pixel in stored semantic maps (``pseudolabel_cache.UNKNOWN_SEMANTIC``).
UNKNOWN_SEMANTIC_PIXEL: Final[int] = 255


def as_tensor(name: str, value: Tensor | np.ndarray, ndim: int) -> Tensor:
    """A tensor view of ``value`` (numpy arrays from the cache are accepted), checked for ``ndim``."""
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(np.ascontiguousarray(value))
    if not isinstance(value, Tensor):
        raise ValueError(
            f"{name}: expected a torch.Tensor or numpy array, got {type(value).__name__}"
        )
    if value.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dims, got shape {tuple(value.shape)}")
    return value


def semantic_ids_from_map(name: str, semantics: Tensor | np.ndarray) -> Int[Tensor, "h w"]:
    """A stored uint8 semantic map (trained ids, 255 unknown) as int64 trained ids with -1.

    Raises:
        ValueError: naming ``name`` if the map is not 2-D uint8 or holds ids other than 0..14, 255.
    """
    sem = as_tensor(name, semantics, 2)
    if sem.dtype != torch.uint8:
        raise ValueError(f"{name}: expected uint8 trained ids (255 = unknown), got {sem.dtype}")
    sem = sem.long()
    unknown = sem == UNKNOWN_SEMANTIC_PIXEL
    bad = ~unknown & (sem >= NUM_TRAIN_CLASSES)
    if bool(bad.any()):
        raise ValueError(
            f"{name}: holds id {int(sem[bad][0])}; expected trained ids 0..{NUM_TRAIN_CLASSES - 1} "
            f"or {UNKNOWN_SEMANTIC_PIXEL} (unknown)"
        )
    return torch.where(unknown, torch.full_like(sem, UNKNOWN_TRAIN_ID), sem)


def semantic_ids(name: str, labels: np.ndarray) -> Int[Tensor, " p"]:
    """Stored uint8 labels read at some pixels (255 = unknown) as int64 trained ids with -1.

    Raises:
        ValueError: naming ``name`` for ids other than 0..14 and 255.
    """
    if labels.dtype != np.uint8:
        raise ValueError(f"{name}: expected uint8 trained ids (255 = unknown), got {labels.dtype}")
    bad = (labels >= NUM_TRAIN_CLASSES) & (labels != UNKNOWN_SEMANTIC_PIXEL)
    if bad.any():
        raise ValueError(
            f"{name}: holds id {int(labels[bad][0])}; expected trained ids "
            f"0..{NUM_TRAIN_CLASSES - 1} or {UNKNOWN_SEMANTIC_PIXEL} (unknown)"
        )
    ids = torch.from_numpy(labels.astype(np.int64))
    return torch.where(ids == UNKNOWN_SEMANTIC_PIXEL, UNKNOWN_TRAIN_ID, ids)


def sample_nearest(image: Tensor, uv_px: Float[Tensor, "p 2"], ref_hw: tuple[int, int]) -> Tensor:
    """Nearest-pixel lookup ``image[row, col]`` of ``(h', w', ...)`` at positions given in ``ref_hw``.

    Args:
        image: ``(h', w', ...)`` map at its own resolution.
        uv_px: ``(p, 2)`` pixel positions in the reference resolution; must lie in the image.
        ref_hw: ``(h, w)`` of the resolution ``uv_px`` is expressed in.

    Returns:
        ``(p, ...)`` the map's values at the pixel that contains each (rescaled) position.
    """
    h_map, w_map = image.shape[:2]
    scale = uv_px.new_tensor([w_map / ref_hw[1], h_map / ref_hw[0]])
    uv_map = uv_px * scale
    col = uv_map[:, 0].floor().long().clamp_(0, w_map - 1)
    row = uv_map[:, 1].floor().long().clamp_(0, h_map - 1)
    return image[row, col]


def sample_features(
    features: Float[Tensor, "h w f"],
    uv_px: Float[Tensor, "p 2"],
    ref_hw: tuple[int, int],
    mode: Literal["bilinear", "nearest"] = "bilinear",
) -> Float[Tensor, "p f"]:
    """VFM features at sub-pixel positions: bilinear between feature-pixel centres, or nearest.

    Positions are normalised by the reference size, so the result does not depend on the map's
    resolution beyond interpolation (``align_corners=False`` matches the pixel-centre convention);
    positions outside the outermost centres take the border value.
    """
    feats = features.float()
    if mode == "nearest":
        return sample_nearest(feats, uv_px, ref_hw)
    if mode != "bilinear":
        raise ValueError(f"sample_features: mode must be 'bilinear' or 'nearest', got {mode!r}")
    size = uv_px.new_tensor([ref_hw[1], ref_hw[0]])
    grid = (uv_px / size * 2.0 - 1.0).view(1, 1, -1, 2)
    chw = feats.permute(2, 0, 1).unsqueeze(0)
    out = F.grid_sample(chw, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out[0, :, 0, :].transpose(0, 1).contiguous()
