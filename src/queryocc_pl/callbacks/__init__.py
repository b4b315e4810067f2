"""Training callbacks: pictures (BEV top views, PCA of features) and throughput."""

from queryocc_pl.callbacks.pictures import OccupancyPictures, log_picture
from queryocc_pl.callbacks.throughput import Throughput

__all__ = ["OccupancyPictures", "Throughput", "log_picture"]
