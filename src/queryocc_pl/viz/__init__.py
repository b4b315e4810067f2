"""Pictures of occupancy and features: the Occ3D palette, top views, camera overlays, PCA."""

from queryocc_pl.viz.camera_overlay import camera_overlay, denormalise_image, project_labels
from queryocc_pl.viz.io import write_png
from queryocc_pl.viz.palette import OCC3D_PALETTE, colourise
from queryocc_pl.viz.pca import pca_components, pca_picture
from queryocc_pl.viz.top_view import (
    bev_to_picture,
    query_targets_top_view,
    semantic_top_view,
    side_by_side,
    top_labels,
)

__all__ = [
    "OCC3D_PALETTE",
    "bev_to_picture",
    "camera_overlay",
    "colourise",
    "denormalise_image",
    "pca_components",
    "pca_picture",
    "project_labels",
    "query_targets_top_view",
    "semantic_top_view",
    "side_by_side",
    "top_labels",
    "write_png",
]
