"""PCA pictures of feature maps (the paper's figure 3: lifted BEV G and processed BEV Z).

The ``c`` channels of a ``(c, X, Y)`` map are projected on their first three principal
components, which become R, G, B after a robust per-channel stretch (1st-99th percentile), so
cells with similar features get similar colours.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.viz.top_view import bev_to_picture

#: Percentiles mapped to 0 and 255; outliers would otherwise wash out the picture.
STRETCH_PERCENTILES: Final[tuple[float, float]] = (1.0, 99.0)


def pca_components(features: Tensor, k: int = 3) -> Tensor:
    """Scores of each cell on the first ``k`` principal components of its channels.

    Args:
        features: ``(c, X, Y)`` feature map.
        k: number of components (fewer channels than ``k`` pad with zeros).

    Returns:
        ``(X, Y, k)`` float32 scores; each component's sign is fixed so that its largest
        loading is positive (SVD signs are arbitrary; this makes pictures reproducible).
    """
    if features.ndim != 3:
        raise ValueError(
            f"pca_components: expected (c, X, Y) features, got {tuple(features.shape)}"
        )
    c, nx, ny = features.shape
    flat = features.detach().float().cpu().reshape(c, nx * ny).T  # (cells, c)
    if not torch.isfinite(flat).all():
        raise ValueError("pca_components: features contain NaN or inf")
    centred = flat - flat.mean(dim=0, keepdim=True)
    # full_matrices=False: Vh is (min(cells, c), c); rows are the principal directions
    _, _, vh = torch.linalg.svd(centred.double(), full_matrices=False)
    vh = vh[:k]
    signs = torch.sign(vh.gather(1, vh.abs().argmax(dim=1, keepdim=True)))
    vh = vh * torch.where(signs == 0, torch.ones_like(signs), signs)
    scores = (centred.double() @ vh.T).float()
    if scores.shape[1] < k:
        scores = torch.cat([scores, scores.new_zeros(scores.shape[0], k - scores.shape[1])], 1)
    return scores.reshape(nx, ny, k)


def stretch_to_uint8(values: np.ndarray) -> np.ndarray:
    """Per-channel percentile stretch of ``(..., k)`` floats to uint8 (constant channels -> 0)."""
    lo, hi = np.percentile(values.reshape(-1, values.shape[-1]), STRETCH_PERCENTILES, axis=0)
    span = np.where(hi - lo > 0, hi - lo, 1.0)
    scaled = np.clip((values - lo) / span, 0.0, 1.0)
    return np.round(scaled * 255.0).astype(np.uint8)


def pca_picture(features: Tensor) -> np.ndarray:
    """``(X, Y, 3)`` uint8 RGB PCA picture of a ``(c, X, Y)`` BEV map (x up, y left)."""
    return bev_to_picture(stretch_to_uint8(pca_components(features, 3).numpy()))
