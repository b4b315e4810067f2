"""The lidar source of a frame: its sweep labelled by projection into its cameras (paper sec. 3.2).

:func:`lidar_cloud` reads a :class:`~queryocc_pl.supervision.frame.FrameObservation`'s lidar
and semantic / VFM maps as the :class:`~queryocc_pl.supervision.config.SupervisionConfig` uses
them, and labels the points with :func:`~queryocc_pl.supervision.lidar_source.label_lidar_points`
and its min-depth filter (``min_depth_margin_m``, ``neighbourhood_px``).
"""

from __future__ import annotations

from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.frame import FrameObservation, as_pixel_map, map_intrinsics
from queryocc_pl.supervision.lidar_source import label_lidar_points
from queryocc_pl.supervision.point_cloud import PointCloud


def lidar_cloud(frame: FrameObservation, config: SupervisionConfig) -> PointCloud:
    """``frame``'s lidar points (``lidar_points``, ``lidar_origin``, ``lidar_time_s``) labelled by
    projection into its cameras' semantic / VFM maps (as ``config`` uses them), or empty."""
    if frame.lidar_points is None or frame.lidar_points.shape[0] == 0:
        return PointCloud.empty()
    semantics = None
    if config.use_semantics and any(s is not None for s in frame.semantics):
        maps = [
            as_pixel_map(f"FrameObservation.semantics[{i}]", s)
            for i, s in enumerate(frame.semantics)
        ]
        semantics = [None if m is None else m.full() for m in maps]
    vfm = frame.vfm if config.use_vfm and any(v is not None for v in frame.vfm) else None
    # label against each camera's map resolution when maps exist, else the image size
    image_hw = list(frame.image_hw)
    intrinsics = frame.intrinsics.clone()
    if semantics is not None:
        for i, sem_map in enumerate(semantics):
            if sem_map is not None:
                map_hw = (int(sem_map.shape[0]), int(sem_map.shape[1]))
                intrinsics[i] = map_intrinsics(frame.intrinsics[i], frame.image_hw[i], map_hw)
                image_hw[i] = map_hw
    return label_lidar_points(
        frame.lidar_points,
        intrinsics,
        frame.ego_SE3_cam,
        image_hw,
        origin_ego=frame.lidar_origin,
        time_s=frame.lidar_time_s,
        semantics=semantics,
        vfm=vfm,
        min_depth_margin_m=config.min_depth_margin_m,
        neighbourhood_px=config.neighbourhood_px,
    )
