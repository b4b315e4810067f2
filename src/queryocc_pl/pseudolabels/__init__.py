"""Pseudo-label caches (metric depth, semantic pseudo-labels, VFM features) and their providers.

Providers with heavy dependencies (``metric3d``, ``grounded_sam``, ``dinov3``) are modules to
import on demand; only the cache, the image selection and the resumable runner load here.
"""

from queryocc_pl.pseudolabels.cache import PseudoLabelCache, PseudoLabelMissingError
from queryocc_pl.pseudolabels.images import (
    DatasetSelection,
    ImageRecord,
    PrepError,
    select_images,
)
from queryocc_pl.pseudolabels.runner import ProductSpec, RunStats, run_resumable

__all__ = [
    "DatasetSelection",
    "ImageRecord",
    "PrepError",
    "ProductSpec",
    "PseudoLabelCache",
    "PseudoLabelMissingError",
    "RunStats",
    "run_resumable",
    "select_images",
]
