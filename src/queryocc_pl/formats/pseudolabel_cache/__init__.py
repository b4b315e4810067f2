"""The on-disk pseudo-label cache, below both the datasets that read it and the providers that
write it.

:mod:`.layout` the folder layout, the manifest and its lock (:class:`CacheFolder`), and the one
check of a layout name (:func:`check_layout`);
:mod:`.checks` the checks of stored entries; :mod:`.entries` the readers and writers
(:class:`PseudoLabelCache`, the class callers use).
"""

from queryocc_pl.formats.pseudolabel_cache.checks import (
    PseudoLabelMissingError,
    check_depth_values,
    check_map_shape,
    check_semantic_ids,
)
from queryocc_pl.formats.pseudolabel_cache.entries import PseudoLabelCache
from queryocc_pl.formats.pseudolabel_cache.layout import (
    CACHE_FORMAT,
    CACHE_VERSION,
    DEFAULT_LAYOUT,
    LAYOUTS,
    PRODUCTS,
    SHUFFLED_PRODUCTS,
    UNKNOWN_SEMANTIC,
    CacheFolder,
    check_layout,
    product_suffix,
)

__all__ = [
    "CACHE_FORMAT",
    "CACHE_VERSION",
    "DEFAULT_LAYOUT",
    "LAYOUTS",
    "PRODUCTS",
    "SHUFFLED_PRODUCTS",
    "UNKNOWN_SEMANTIC",
    "CacheFolder",
    "PseudoLabelCache",
    "PseudoLabelMissingError",
    "check_depth_values",
    "check_layout",
    "check_map_shape",
    "check_semantic_ids",
    "product_suffix",
]
