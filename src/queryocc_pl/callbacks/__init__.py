"""Trainer callbacks and plugins: pictures, throughput, ``last.ckpt`` every N steps, atomic
checkpoint writes, and the writer of ``predict``'s files."""

from queryocc_pl.callbacks.atomic_checkpoint_io import AtomicCheckpointIO
from queryocc_pl.callbacks.last_checkpoint import LastCheckpoint
from queryocc_pl.callbacks.pictures import OccupancyPictures, log_picture
from queryocc_pl.callbacks.prediction_writer import OccupancyPredictionWriter
from queryocc_pl.callbacks.throughput import Throughput

__all__ = [
    "AtomicCheckpointIO",
    "LastCheckpoint",
    "OccupancyPictures",
    "OccupancyPredictionWriter",
    "Throughput",
    "log_picture",
]
