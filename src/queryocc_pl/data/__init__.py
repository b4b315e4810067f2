"""Datamodules and the unified batch they all emit."""

from queryocc_pl.data.batch import QueryOccBatch, QueryOccSample, collate_samples

__all__ = ["QueryOccBatch", "QueryOccSample", "collate_samples"]
