"""Pseudo-label caches (metric depth, semantic pseudo-labels, VFM features) and their providers."""

from queryocc_pl.pseudolabels.cache import PseudoLabelCache, PseudoLabelMissingError

__all__ = ["PseudoLabelCache", "PseudoLabelMissingError"]
