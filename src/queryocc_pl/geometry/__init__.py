"""Geometry core: contraction, depth bins, SE(3), pinhole cameras and the Occ3D voxel grid."""

from queryocc_pl.geometry.contraction import contract, contraction_scale, uncontract
from queryocc_pl.geometry.depth_bins import depth_to_bin, log_linear_depth_bins, uniform_depth_bins
from queryocc_pl.geometry.pinhole import in_image, project, scale_crop_intrinsics, unproject
from queryocc_pl.geometry.se3 import (
    UNIT_ROTATION_TOLERANCE,
    check_rotation_matrix,
    rotation_from_quaternion_wxyz,
    se3_apply,
    se3_compose,
    se3_from_rotation_translation,
    se3_inverse,
    se3_translation,
    unit_quaternion_wxyz,
)
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID, VoxelGrid

__all__ = [
    "OCC3D_GRID",
    "UNIT_ROTATION_TOLERANCE",
    "VoxelGrid",
    "check_rotation_matrix",
    "contract",
    "contraction_scale",
    "depth_to_bin",
    "in_image",
    "log_linear_depth_bins",
    "project",
    "rotation_from_quaternion_wxyz",
    "scale_crop_intrinsics",
    "se3_apply",
    "se3_compose",
    "se3_from_rotation_translation",
    "se3_inverse",
    "se3_translation",
    "uncontract",
    "uniform_depth_bins",
    "unit_quaternion_wxyz",
    "unproject",
]
