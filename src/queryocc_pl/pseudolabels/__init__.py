"""Pseudo-label caches (metric depth, semantic pseudo-labels, VFM features) and their providers.

The cache format (:mod:`.cache`) sits below the data stage, which reads it, and the providers,
which write it: this package's namespace loads only the cache. The image selection
(:mod:`.images`), the resumable runner (:mod:`.runner`), the providers (``lidar_depth``,
``metric3d``, ``grounded_sam``, ``dinov3``, ``lidarseg``) and importers (``gaussianflowocc``)
read datasets through ``queryocc_pl.data`` and are imported from their modules.
"""

from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache, PseudoLabelMissingError

__all__ = ["PseudoLabelCache", "PseudoLabelMissingError"]
