"""Occ3D evaluation metrics, one module each (import from the module that defines a name):

* :mod:`~queryocc_pl.metrics.occupancy_iou`: voxel mIoU (``OccupancyIoU`` and its functional
  twin ``occupancy_iou``);
* :mod:`~queryocc_pl.metrics.rayiou`: RayIoU (``RayIoU``, ``rayiou``), cast with
  :mod:`~queryocc_pl.metrics.rays` from the origins of :mod:`~queryocc_pl.metrics.ray_origins`;
* :mod:`~queryocc_pl.metrics.threshold_sweep`, :mod:`~queryocc_pl.metrics.lidarseg`;
* :mod:`~queryocc_pl.metrics.protocols` and :mod:`~queryocc_pl.metrics.report`: the protocol
  constants and the report, without torchmetrics.

The package imports none of them itself: torchmetrics takes seconds to import (its audio and
image packages), which a console script that only reads a report or a constant should not pay.
"""
