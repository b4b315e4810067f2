"""The ego vehicle and its cameras in 3D: a box for the car, a wire frustum per camera.

The ego frame is x forward, y left, z up, origin on the ground below the rear axle (nuScenes'
convention, which the simtown world and the Occ3D grid share). The box is the nuScenes car
(Renault Zoe: 4.084 x 1.730 x 1.562 m) with the rear axle :data:`EGO_REAR_OVERHANG_M` from the
rear bumper; it marks where the car is, it is not a calibrated shape.

Frustums come only from real calibration: the sample's ``intrinsics`` (of the network input image,
px) and ``ego_SE3_cam``. Where those are unknown (a folder of labels without the dataset), the
viewer draws no frustum rather than a made-up rig.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from jaxtyping import Float, Float32

EGO_LENGTH_M: Final[float] = 4.084
EGO_WIDTH_M: Final[float] = 1.730
EGO_HEIGHT_M: Final[float] = 1.562
EGO_REAR_OVERHANG_M: Final[float] = 1.0
#: how far each frustum is drawn from its camera centre
FRUSTUM_DEPTH_M: Final[float] = 3.0


def ego_box_corners() -> Float32[np.ndarray, "8 3"]:
    """The ego box's 8 corners in the ego frame, metres: bit 0 of the index selects x max,
    bit 1 y max, bit 2 z max."""
    x = (-EGO_REAR_OVERHANG_M, EGO_LENGTH_M - EGO_REAR_OVERHANG_M)
    y = (-0.5 * EGO_WIDTH_M, 0.5 * EGO_WIDTH_M)
    z = (0.0, EGO_HEIGHT_M)
    return np.array(
        [[x[i & 1], y[(i >> 1) & 1], z[(i >> 2) & 1]] for i in range(8)], dtype=np.float32
    )


#: the 12 triangles of a box over :func:`ego_box_corners`, outward facing
BOX_TRIANGLES: Final[np.ndarray] = np.array(
    [
        [0, 2, 1], [1, 2, 3],  # z min
        [4, 5, 6], [5, 7, 6],  # z max
        [0, 1, 4], [1, 5, 4],  # y min
        [2, 6, 3], [3, 6, 7],  # y max
        [0, 4, 2], [2, 4, 6],  # x min
        [1, 3, 5], [3, 7, 5],  # x max
    ],
    dtype=np.int32,
)  # fmt: skip


@dataclass(frozen=True)
class CameraRigView:
    """The calibrated cameras of one sample, as the network saw them.

    Attributes:
        intrinsics: ``(n, 3, 3)`` pinhole intrinsics of the input images, px.
        ego_SE3_cam: ``(n, 4, 4)`` camera (x right, y down, z forward) -> ego t0.
        image_hw: ``(h, w)`` of the input images, px.
    """

    intrinsics: Float[np.ndarray, "n_cams 3 3"]
    ego_SE3_cam: Float[np.ndarray, "n_cams 4 4"]
    image_hw: tuple[int, int]

    def __post_init__(self) -> None:
        n = self.intrinsics.shape[0]
        if self.intrinsics.shape != (n, 3, 3) or self.ego_SE3_cam.shape != (n, 4, 4):
            raise ValueError(
                f"CameraRigView: intrinsics {self.intrinsics.shape} and ego_SE3_cam "
                f"{self.ego_SE3_cam.shape} must be (n, 3, 3) and (n, 4, 4)"
            )


def frustum_segments(
    rig: CameraRigView, depth_m: float = FRUSTUM_DEPTH_M
) -> Float32[np.ndarray, "s 2 3"]:
    """Line segments of every camera's frustum in the ego frame, metres.

    Per camera 8 segments: centre -> each image corner at ``depth_m`` along the optical axis,
    and the rectangle of the image plane there (corner order top-left, top-right,
    bottom-right, bottom-left).
    """
    h_px, w_px = rig.image_hw
    corners_uv1 = np.array([[0, 0, 1], [w_px, 0, 1], [w_px, h_px, 1], [0, h_px, 1]], np.float64)
    segments = []
    for intrinsics, ego_SE3_cam in zip(rig.intrinsics, rig.ego_SE3_cam, strict=True):
        rays_cam = corners_uv1 @ np.linalg.inv(intrinsics.astype(np.float64)).T  # z = 1
        corners_cam = rays_cam * depth_m
        rotation, centre = ego_SE3_cam[:3, :3].astype(np.float64), ego_SE3_cam[:3, 3]
        corners_ego = corners_cam @ rotation.T + centre
        for c in range(4):
            segments.append([centre, corners_ego[c]])
            segments.append([corners_ego[c], corners_ego[(c + 1) % 4]])
    if not segments:
        return np.zeros((0, 2, 3), dtype=np.float32)
    return np.asarray(segments, dtype=np.float32)


def segments_polyline(
    segments: Float[np.ndarray, "s 2 3"],
) -> tuple[list[float | None], list[float | None], list[float | None]]:
    """x, y, z lists of a polyline that draws ``segments`` apart (None breaks the line), the form
    plotly's ``scatter3d`` lines take."""
    xs: list[float | None] = []
    ys: list[float | None] = []
    zs: list[float | None] = []
    for a, b in segments.astype(np.float64):
        xs += [float(a[0]), float(b[0]), None]
        ys += [float(a[1]), float(b[1]), None]
        zs += [float(a[2]), float(b[2]), None]
    return xs, ys, zs
