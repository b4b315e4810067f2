"""Self-supervision: window frames -> 4D queries and targets, and the multi-task loss.

The one training path is :func:`queryocc_pl.supervision.builder.build_supervision` (every
dataset hands it ``FrameObservation`` s already in ego t0, ``frame``; its settings are
``config.SupervisionConfig``): the sources (``pseudo_points`` over ``pseudo_source``'s lift,
``lidar_points`` over ``lidar_source``) make each frame's :class:`PointCloud`, ``subsample``
keeps N points per frame, ``generate_queries`` draws the balanced 4D queries, ``depth_targets``
gives the depth-bin targets; :class:`QueryOccLoss` combines the terms on the decoder's
:class:`QueryOutputs` (``model_outputs``, beside the rendering's :class:`RenderedRays`);
``queryocc-bench queries`` times the builder. The builder is imported from its module, not re-exported here (it imports
this package); so are ``frame``, ``config`` and the two frame sources.
"""

from queryocc_pl.supervision.class_weights import class_weights, log_frequency_weights
from queryocc_pl.supervision.depth_targets import depth_targets, pool_depth_map
from queryocc_pl.supervision.lidar_source import label_lidar_points, min_depth_visibility
from queryocc_pl.supervision.losses import LossOutput, QueryOccLoss
from queryocc_pl.supervision.model_outputs import QueryOutputs, RenderedRays
from queryocc_pl.supervision.point_cloud import PointCloud
from queryocc_pl.supervision.pseudo_source import lift_depth_map
from queryocc_pl.supervision.queries import (
    DEFAULT_DELTA_M,
    QueryTargets,
    free_space_queries,
    generate_queries,
)
from queryocc_pl.supervision.subsample import subsample, subsample_indices

__all__ = [
    "DEFAULT_DELTA_M",
    "LossOutput",
    "PointCloud",
    "QueryOccLoss",
    "QueryOutputs",
    "QueryTargets",
    "RenderedRays",
    "class_weights",
    "depth_targets",
    "free_space_queries",
    "generate_queries",
    "label_lidar_points",
    "lift_depth_map",
    "log_frequency_weights",
    "min_depth_visibility",
    "pool_depth_map",
    "subsample",
    "subsample_indices",
]
