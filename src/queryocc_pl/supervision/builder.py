"""Dataset-agnostic assembly of one sample's supervision from its temporal window.

Every datamodule (nuScenes, AV2, nuPlan, simtown) turns the frames of a window into
:class:`FrameObservation`s — calibration and poses already expressed in ego t0, plus whatever
pseudo-labels and lidar the dataset has — and :func:`build_supervision` does the rest the same
way for all of them: lift pseudo depth, label lidar by camera projection with min-depth filtering,
subsample each frame, generate the balanced 4D queries and the depth-bin targets of the input
cameras. Keeping this in one place is what makes mixed datasets behave identically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.geometry import scale_crop_intrinsics
from queryocc_pl.geometry.strides import FEATURE_STRIDES
from queryocc_pl.supervision import (
    DEFAULT_DELTA_M,
    PointCloud,
    depth_targets,
    free_space_queries,
    generate_queries,
    label_lidar_points,
    lift_depth_map,
    subsample,
)
from queryocc_pl.supervision.lidar_source import (
    DEFAULT_MIN_DEPTH_MARGIN_M,
    DEFAULT_NEIGHBOURHOOD_PX,
)

SupervisionSource = Literal["pseudo", "lidar", "union"]


@dataclass(frozen=True)
class SupervisionConfig:
    """How a sample's queries are made (paper sec. 3.2 and the supplement).

    Attributes:
        source: ``pseudo`` (lifted depth maps + semantic pseudo-labels, the camera-only QueryOcc),
            ``lidar`` (lidar labelled by camera projection), or ``union`` (QueryOcc+).
        offsets: frame offsets of the temporal window (keyframes; 0 = the input frame).
        points_per_frame: points kept per frame after subsampling.
        strategy: ``uniform`` (default), ``dynamic`` (up-weight dynamic classes by
            ``dynamic_factor``) or ``voxel`` (uniform over 0.4 m voxels).
        n_queries: queries per sample (half free, half occupied).
        delta_m: length of the occupied buffer behind each point.
        max_range_m: drop points beyond this |x|/|y| (the "short supervision range" ablation).
        candidate_factor: pseudo depth maps are lifted with a pixel stride that leaves about this
            many times ``points_per_frame`` candidates per frame before subsampling.
        min_depth_margin_m, neighbourhood_px: the lidar min-depth filter.
        max_depth_m: the supervised range along a ray: pseudo depth beyond it (the sky, where a
            metric-depth model returns its far limit) is no surface.
        free_space_rays: rays whose pseudo depth lies beyond ``max_depth_m`` still observed free
            space: they give negatives up to ``max_depth_m`` (their share of the negatives equals
            their share of the lifted pixels) and no positive. Off = such pixels are ignored.
        free_ray_length_m: where free-space rays end (default ``max_depth_m``); a shorter length
            concentrates their negatives in the evaluated volume (+-40 m) instead of the far sky.
        negative_sampling: ``ray`` (the paper: negatives uniform along each ray) or ``volume``
            (uniform in the swept volume, more negatives in far free space).
        use_semantics: take semantic labels from the cache when it has them.
        use_vfm: take VFM features from the cache when it has them.
        depth_stride: input pixels per depth-target cell; must equal the network's
            ``encoder.feature_stride`` (16, or 8 for a denser frustum at small inputs).
    """

    source: SupervisionSource = "pseudo"
    offsets: tuple[int, ...] = (-3, -2, -1, 0, 1, 2, 3)
    points_per_frame: int = 30_000
    strategy: Literal["uniform", "dynamic", "voxel"] = "uniform"
    dynamic_factor: float = 2.0
    n_queries: int = 800_000
    delta_m: float = DEFAULT_DELTA_M
    max_range_m: float | None = None
    candidate_factor: float = 4.0
    min_depth_margin_m: float = DEFAULT_MIN_DEPTH_MARGIN_M
    neighbourhood_px: int = DEFAULT_NEIGHBOURHOOD_PX
    max_depth_m: float = 180.0
    free_space_rays: bool = True
    free_ray_length_m: float | None = None
    negative_sampling: Literal["ray", "volume"] = "ray"
    use_semantics: bool = True
    use_vfm: bool = False
    depth_stride: int = 16

    def __post_init__(self) -> None:
        if self.source not in ("pseudo", "lidar", "union"):
            raise ValueError(
                f"supervision.source must be pseudo, lidar or union, got {self.source!r}"
            )
        if 0 not in self.offsets:
            raise ValueError(
                f"supervision.offsets must contain 0 (the input frame), got {self.offsets}"
            )
        if self.points_per_frame < 1 or self.n_queries < 2:
            raise ValueError("supervision.points_per_frame must be >= 1 and n_queries >= 2")
        if self.depth_stride not in FEATURE_STRIDES:
            raise ValueError(
                f"supervision.depth_stride must be {' or '.join(map(str, FEATURE_STRIDES))} (the "
                f"encoder's feature_stride), got {self.depth_stride}"
            )

    @property
    def uses_pseudo(self) -> bool:
        return self.source in ("pseudo", "union")

    @property
    def uses_lidar(self) -> bool:
        return self.source in ("lidar", "union")


@dataclass
class FrameObservation:
    """One frame of the window, all geometry already in ego t0.

    Attributes:
        time_s: the frame's reference time minus t0.
        ego_SE3_cam: ``(n, 4, 4)`` camera -> ego t0 at each camera's capture time.
        intrinsics: ``(n, 3, 3)`` of the stored (full-size) images, px.
        image_hw: per camera ``(h, w)`` of the stored images.
        cam_time_s: ``(n,)`` capture time minus t0.
        depth_m, semantics, vfm: per camera pseudo-label maps (any resolution) or None.
        lidar_points: ``(p, 3)`` lidar points in ego t0, or None.
        lidar_origin: ``(3,)`` or ``(p, 3)`` lidar origin(s) in ego t0.
        lidar_time_s: the sweep's time minus t0.
    """

    time_s: float
    ego_SE3_cam: Tensor
    intrinsics: Tensor
    image_hw: list[tuple[int, int]]
    cam_time_s: Tensor
    depth_m: list[np.ndarray | None] = field(default_factory=list)
    semantics: list[np.ndarray | None] = field(default_factory=list)
    vfm: list[np.ndarray | None] = field(default_factory=list)
    lidar_points: Tensor | None = None
    lidar_origin: Tensor | None = None
    lidar_time_s: float = 0.0


@dataclass(frozen=True)
class SupervisionTargets:
    """The supervision keys of a :class:`~queryocc_pl.data.batch.QueryOccSample`."""

    queries: Tensor
    occ: Tensor
    sem: Tensor
    depth: Tensor
    vfm: Tensor | None
    vfm_mask: Tensor | None
    num_points: int


def _map_intrinsics(
    intrinsics: Tensor, image_hw: tuple[int, int], map_hw: tuple[int, int]
) -> Tensor:
    """Intrinsics of a map stored at ``map_hw`` for an image of ``image_hw``."""
    return scale_crop_intrinsics(intrinsics, map_hw[1] / image_hw[1], map_hw[0] / image_hw[0])


def _pseudo_cloud(
    frame: FrameObservation, config: SupervisionConfig
) -> tuple[PointCloud, PointCloud, PointCloud]:
    """Lifted pseudo depth: (surface points, free-space rays truncated at ``free_ray_length_m``,
    the points of those rays at their own far depth)."""
    clouds = []
    n_cams = frame.ego_SE3_cam.shape[0]
    for i in range(n_cams):
        depth = frame.depth_m[i] if i < len(frame.depth_m) else None
        if depth is None:
            continue
        if depth.ndim != 2:  # the cache reader checks its entries; this guards other callers
            raise ValueError(
                f"FrameObservation.depth_m[{i}]: expected a (h, w) depth map, got shape "
                f"{tuple(depth.shape)}"
            )
        map_hw = (int(depth.shape[0]), int(depth.shape[1]))
        wanted = config.candidate_factor * config.points_per_frame / n_cams
        stride = max(1, int(math.sqrt(map_hw[0] * map_hw[1] / max(wanted, 1.0))))
        semantics = (
            frame.semantics[i] if config.use_semantics and i < len(frame.semantics) else None
        )
        vfm = frame.vfm[i] if config.use_vfm and i < len(frame.vfm) else None
        clouds.append(
            lift_depth_map(
                depth,
                _map_intrinsics(frame.intrinsics[i], frame.image_hw[i], map_hw),
                frame.ego_SE3_cam[i],
                time_s=float(frame.cam_time_s[i]),
                semantics=semantics,
                vfm=vfm,
                pixel_stride=stride,
            )
        )
    if not clouds:
        return PointCloud.empty(), PointCloud.empty(), PointCloud.empty()
    cloud = PointCloud.concat(clouds)
    ray = cloud.points_ego - cloud.origins_ego
    range_m = ray.norm(dim=1)
    far = range_m > config.max_depth_m
    if not bool(far.any()):
        return cloud, PointCloud.empty(), PointCloud.empty()
    far_points = cloud.select(far)
    length_m = config.max_depth_m if config.free_ray_length_m is None else config.free_ray_length_m
    scale = (min(length_m, config.max_depth_m) / range_m[far]).unsqueeze(1)
    free = replace(far_points, points_ego=far_points.origins_ego + ray[far] * scale)
    return cloud.select(~far), free, far_points


def _lidar_cloud(frame: FrameObservation, config: SupervisionConfig) -> PointCloud:
    if frame.lidar_points is None or frame.lidar_points.shape[0] == 0:
        return PointCloud.empty()
    semantics = (
        frame.semantics
        if config.use_semantics and any(s is not None for s in frame.semantics)
        else None
    )
    vfm = frame.vfm if config.use_vfm and any(v is not None for v in frame.vfm) else None
    # label against each camera's map resolution when maps exist, else the image size
    image_hw = list(frame.image_hw)
    intrinsics = frame.intrinsics.clone()
    if semantics is not None:
        for i, sem_map in enumerate(semantics):
            if sem_map is not None:
                map_hw = (int(sem_map.shape[0]), int(sem_map.shape[1]))
                intrinsics[i] = _map_intrinsics(frame.intrinsics[i], frame.image_hw[i], map_hw)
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


def build_supervision(
    frames: list[FrameObservation],
    current: int,
    input_ego_SE3_cam: Tensor,
    input_intrinsics: Tensor,
    input_hw: tuple[int, int],
    config: SupervisionConfig,
    generator: torch.Generator,
    where: str = "sample",
) -> SupervisionTargets:
    """Queries, targets and depth targets of one sample.

    Args:
        frames: the window's frames (any order); ``frames[current]`` is the input frame.
        input_ego_SE3_cam, input_intrinsics: ``(n, 4, 4)``, ``(n, 3, 3)`` of the network input
            images (after resize/crop), for the depth targets.
        input_hw: network input ``(H, W)``; depth targets are at ``config.depth_stride``.
        where: names the sample in error messages.

    Raises:
        ValueError: when the window yields no supervision point at all.
    """
    per_frame: list[PointCloud] = []
    free_rays: list[PointCloud] = []
    n_surface_px = n_free_px = 0
    depth_source: PointCloud | None = None
    for f, frame in enumerate(frames):
        parts = []
        far_points = PointCloud.empty()
        if config.uses_pseudo:
            surface, free, far_points = _pseudo_cloud(frame, config)
            parts.append(surface)
            n_surface_px += len(surface)
            n_free_px += len(free)
            if config.free_space_rays and len(free):
                free_rays.append(subsample(free, config.points_per_frame, generator=generator))
        if config.uses_lidar:
            parts.append(_lidar_cloud(frame, config))
        cloud = PointCloud.concat(parts) if len(parts) > 1 else parts[0]
        if f == current:
            # The paper supervises depth with lidar when lidar is the source, else with pseudo
            # depth, including the far limit of sky pixels: they train the infinity bin.
            if config.uses_lidar:
                depth_source = parts[-1]
            else:
                depth_source = (
                    PointCloud.concat([parts[0], far_points]) if len(far_points) else parts[0]
                )
        if len(cloud):
            per_frame.append(
                subsample(
                    cloud,
                    config.points_per_frame,
                    strategy=config.strategy,
                    dynamic_factor=config.dynamic_factor,
                    generator=generator,
                )
            )
    if not per_frame:
        raise ValueError(
            f"{where}: no supervision point in the whole temporal window (source {config.source!r}); "
            "check the pseudo-label cache or the lidar files"
        )
    cloud = PointCloud.concat(per_frame)
    targets = generate_queries(
        cloud,
        config.n_queries,
        config.delta_m,
        generator=generator,
        max_range_m=config.max_range_m,
        negative_sampling=config.negative_sampling,
    )
    queries = targets.queries
    if free_rays:
        # negatives are first in `targets`; free-space rays take their pixel share of them
        n_free = round((config.n_queries // 2) * n_free_px / max(n_free_px + n_surface_px, 1))
        if n_free > 0:
            queries = queries.clone()
            queries[:n_free] = free_space_queries(
                PointCloud.concat(free_rays), n_free, generator, config.negative_sampling
            )
    n_cams = input_ego_SE3_cam.shape[0]
    feature_stride = config.depth_stride
    hf, wf = input_hw[0] // feature_stride, input_hw[1] // feature_stride
    if depth_source is not None and len(depth_source):
        depth = depth_targets(
            depth_source.points_ego,
            input_ego_SE3_cam,
            input_intrinsics,
            input_hw,
            stride=feature_stride,
        )
    else:
        depth = torch.zeros(n_cams, hf, wf)
    return SupervisionTargets(
        queries=queries,
        occ=targets.occ,
        sem=targets.sem,
        depth=depth,
        vfm=targets.vfm,
        vfm_mask=targets.vfm_mask,
        num_points=len(cloud),
    )
