"""Sparse depth maps from a keyframe's own lidar sweep: Argoverse 2, nuPlan and rig logs
(``queryocc-prep depth --provider lidar`` on those datasets).

The keyframe's points (an AV2 sweep merges both roof lidars in the ego frame at the sweep time;
a nuPlan ``MergedPointCloud`` merges its five lidars in the frame of the ``lidar`` row; a rig
log's ``lidar/<timestamp_ns>.npy`` is in the lidar frame) are moved
into each camera with the ego pose at the *image's* time, as for nuScenes
(:mod:`queryocc_pl.pseudolabels.lidar_depth`, whose projection and nearest-point rule this uses):

    cam_SE3_lidar = inv(world_SE3_ego(t_image) @ ego_SE3_cam) @ world_SE3_lidar(t_sweep).

Only the keyframe's sweep is projected (``--sweeps`` is nuScenes-only: it follows the devkit's
``sample_data`` chain). Returns within ``min_range_m`` of the lidar that measured them hit the ego
body and are dropped, by the rule the datasets apply to their lidar supervision (AV2: the
distance to the up or the down lidar, told apart by ``laser_number``; nuPlan: to the merged
lidar's origin; rig logs: the horizontal distance to the lidar).

A rig camera recorded through a distorting lens is labelled as the pinhole camera of its
undistorted image (the recorded ``K``, the image the rig-log dataset reads), so the projection
needs nothing of the lens.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Float

from queryocc_pl.data.av2_dataset import read_av2_sweep
from queryocc_pl.data.nuplan_dataset import read_nuplan_lidar
from queryocc_pl.data.rig_log_dataset import read_rig_sweep
from queryocc_pl.pseudolabels.images import ImageRecord, KeyframeLidar, PrepError
from queryocc_pl.pseudolabels.lidar_depth import (
    DEFAULT_MIN_LIDAR_RANGE_M,
    camera_depth_map,
    transform_points,
)


def read_keyframe_points(
    root: Path, lidar: KeyframeLidar, min_range_m: float = DEFAULT_MIN_LIDAR_RANGE_M
) -> Float[np.ndarray, "p 3"]:
    """The sweep's finite points in its own frame, ego-body returns dropped (float64, metres).

    Raises:
        PrepError: an unknown ``lidar.kind``; the readers raise for a missing or corrupt file.
    """
    path = root / lidar.filename
    if lidar.kind == "av2":
        points, lidar_id = read_av2_sweep(path)
        origins = lidar.origins_lidar[lidar_id]
    elif lidar.kind == "nuplan":
        points = read_nuplan_lidar(path)
        origins = lidar.origins_lidar[0]
    elif lidar.kind == "rig":  # RigLogDataset's rule: the horizontal distance to the lidar
        points = read_rig_sweep(path).astype(np.float64)
        horizontal_m = np.linalg.norm(points[:, :2] - lidar.origins_lidar[0, :2], axis=1)
        return points[horizontal_m > min_range_m]
    else:
        raise PrepError(f"{path}: unknown keyframe lidar kind {lidar.kind!r}")
    points = points.astype(np.float64)
    return points[np.linalg.norm(points - origins, axis=1) > min_range_m]


class KeyframeLidarDepthProvider:
    """Sparse lidar depth for the keyframe camera images of AV2, nuPlan and rig logs.

    Args:
        dataroot: the image root the sweeps' file names are relative to.
        scale: stored resolution relative to the image, in (0, 1].
        min_range_m: drop returns nearer than this to their lidar: the ego body.
    """

    def __init__(
        self,
        dataroot: str | Path,
        scale: float = 1.0,
        min_range_m: float = DEFAULT_MIN_LIDAR_RANGE_M,
    ) -> None:
        self.dataroot = Path(dataroot)
        self.scale = scale
        self.min_range_m = min_range_m
        self._points_key: str | None = None
        self._points_world: np.ndarray | None = None

    @property
    def parameters(self) -> dict[str, Any]:
        return {"sweeps": 0, "scale": self.scale, "min_range_m": self.min_range_m}

    def points_world(self, lidar: KeyframeLidar) -> Float[np.ndarray, "p 3"]:
        """The sweep's points in the world frame (cached for the cameras of one keyframe)."""
        if self._points_key != lidar.filename:
            points = read_keyframe_points(self.dataroot, lidar, self.min_range_m)
            self._points_world = transform_points(lidar.world_SE3_lidar, points)
            self._points_key = lidar.filename
        assert self._points_world is not None
        return self._points_world

    def __call__(self, record: ImageRecord) -> Float[np.ndarray, "h w"]:
        """``(h, w)`` float32 sparse z-depth (metres, 0 = none) at the stored resolution."""
        if record.lidar is None:
            raise PrepError(
                f"{record.rel}: its keyframe has no lidar sweep (a rig log without lidar: "
                "depth --provider metric3d instead)"
            )
        return camera_depth_map(record.camera, self.points_world(record.lidar), self.scale)
