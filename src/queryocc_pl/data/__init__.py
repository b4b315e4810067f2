"""Datamodules and the unified batch they all emit."""

from queryocc_pl.data.batch import (
    BadSample,
    QueryOccBatch,
    QueryOccSample,
    SkippedBatch,
    collate_samples,
)

__all__ = ["BadSample", "QueryOccBatch", "QueryOccSample", "SkippedBatch", "collate_samples"]
