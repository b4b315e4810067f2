"""Occ3D evaluation metrics: voxel mIoU and RayIoU (torchmetrics classes and functional twins)."""

from queryocc_pl.metrics.occupancy_iou import OccupancyIoU, occupancy_iou
from queryocc_pl.metrics.ray_origins import rayiou_origins
from queryocc_pl.metrics.rayiou import RAYIOU_THRESHOLDS_M, RayIoU, rayiou
from queryocc_pl.metrics.rays import cast_rays, lidar_ray_directions, traverse_first_hits
from queryocc_pl.occ3d import load_occ3d_labels, rayiou_origins_from_poses, select_ray_origins

__all__ = [
    "RAYIOU_THRESHOLDS_M",
    "OccupancyIoU",
    "RayIoU",
    "cast_rays",
    "lidar_ray_directions",
    "load_occ3d_labels",
    "occupancy_iou",
    "rayiou",
    "rayiou_origins",
    "rayiou_origins_from_poses",
    "select_ray_origins",
    "traverse_first_hits",
]
