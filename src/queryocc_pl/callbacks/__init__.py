"""Trainer callbacks and plugins: pictures, throughput, progress lines for logs without a
terminal, ``last.ckpt`` every N steps, atomic checkpoint writes, the writer of ``predict``'s files
and the validation volume as wandb 3D objects."""

from queryocc_pl.callbacks.atomic_checkpoint_io import AtomicCheckpointIO
from queryocc_pl.callbacks.last_checkpoint import LastCheckpoint
from queryocc_pl.callbacks.pictures import OccupancyPictures, log_picture
from queryocc_pl.callbacks.prediction_writer import OccupancyPredictionWriter
from queryocc_pl.callbacks.progress_log import ProgressLog
from queryocc_pl.callbacks.throughput import Throughput
from queryocc_pl.callbacks.volume_object3d import VolumeObject3D

__all__ = [
    "AtomicCheckpointIO",
    "LastCheckpoint",
    "OccupancyPictures",
    "OccupancyPredictionWriter",
    "ProgressLog",
    "Throughput",
    "VolumeObject3D",
    "log_picture",
]
