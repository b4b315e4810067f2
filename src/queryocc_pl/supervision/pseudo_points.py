"""The pseudo-point source: a frame's camera pixels drawn, lifted and labelled (paper sec. 3.2).

Each frame's pseudo points are drawn uniformly from all valid pixels of all its cameras, anew per
sample (:func:`~queryocc_pl.supervision.pixel_draw.draw_frame_pixels`), and only the drawn
pixels are lifted (:func:`~queryocc_pl.supervision.pseudo_source.lift_pixels`) with their
semantic pseudo-label and VFM feature. The ``dynamic`` and ``voxel`` strategies weigh every
valid pixel. Pixels whose ray is longer than ``max_depth_m`` (the sky) become free-space rays.
The input frame's pseudo depth maps also give the depth targets (:func:`pseudo_depth_targets`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

from queryocc_pl.classes import UNKNOWN_TRAIN_ID
from queryocc_pl.formats.pixel_maps import PixelMap
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.depth_targets import map_depth_targets
from queryocc_pl.supervision.frame import FrameObservation, as_pixel_map, map_intrinsics
from queryocc_pl.supervision.image_sampling import (
    as_tensor,
    sample_features,
    sample_nearest,
    semantic_ids,
)
from queryocc_pl.supervision.pixel_draw import CameraPixels, draw_frame_pixels, select_parts
from queryocc_pl.supervision.point_cloud import PointCloud
from queryocc_pl.supervision.pseudo_source import lift_pixels
from queryocc_pl.supervision.subsample import subsample, weighted_indices


@dataclass
class PseudoPoints:
    """One frame's pseudo points.

    Attributes:
        surface: the supervised surface (at most ``points_per_frame`` points).
        free: the free-space rays, truncated at ``free_ray_length_m``.
        surface_px, far_px: the frame's estimated numbers of valid and far pixels.
    """

    surface: PointCloud
    free: PointCloud
    surface_px: float
    far_px: float


@dataclass
class FrameMaps:
    """A frame's pseudo-label maps per camera, as the draw and the lift read them.

    Attributes:
        depth: the depth map, or None.
        intrinsics: ``(3, 3)`` of the depth map (of the image where there is none), px.
        semantics_same: semantics of the depth's size (read at the drawn pixels), or None.
        semantics_other: semantics of another size (looked up by position), or None.
    """

    depth: list[PixelMap | None]
    intrinsics: list[Tensor]
    semantics_same: list[PixelMap | None]
    semantics_other: list[PixelMap | None]


def frame_maps(frame: FrameObservation, use_semantics: bool) -> FrameMaps:
    """Per camera of ``frame``: depth map, its intrinsics and the semantics (``use_semantics``)
    split by whether they share the depth's size."""
    n_cams = frame.ego_SE3_cam.shape[0]
    maps = FrameMaps([], [], [], [])
    for i in range(n_cams):
        d = as_pixel_map(
            f"FrameObservation.depth_m[{i}]", frame.depth_m[i] if i < len(frame.depth_m) else None
        )
        sem = None
        if use_semantics and i < len(frame.semantics):
            sem = as_pixel_map(f"FrameObservation.semantics[{i}]", frame.semantics[i])
        maps.depth.append(d)
        maps.intrinsics.append(
            frame.intrinsics[i]
            if d is None
            else map_intrinsics(frame.intrinsics[i], frame.image_hw[i], d.hw)
        )
        co_indexed = sem is not None and d is not None and sem.hw == d.hw
        maps.semantics_same.append(sem if co_indexed else None)
        maps.semantics_other.append(None if co_indexed else sem)
    return maps


def lift_frame_pixels(
    frame: FrameObservation, pixels: list[CameraPixels], maps: FrameMaps, use_vfm: bool
) -> PointCloud:
    """Lift drawn pixels (per camera, :func:`lift_pixels`) with their labels and, with
    ``use_vfm``, features, into one cloud in ego t0."""
    parts = [p for p in pixels if len(p)]
    if not parts:
        return PointCloud.empty()
    n = sum(len(p) for p in parts)
    points = np.empty((n, 3), dtype=np.float32)
    origins = np.empty((n, 3), dtype=np.float32)
    times = np.empty(n, dtype=np.float32)
    sem = np.full(n, UNKNOWN_TRAIN_ID, dtype=np.int64)
    features: list[tuple[slice, Tensor]] = []
    first = 0
    for part in parts:
        c = part.camera
        rows = slice(first, first + len(part))
        first += len(part)
        hw = maps.depth[c].hw  # type: ignore[union-attr]
        lifted = lift_pixels(part.pixel, hw, part.depth_m, maps.intrinsics[c], frame.ego_SE3_cam[c])
        uv_px = torch.from_numpy(lifted.uv_px)
        points[rows] = lifted.points_ego
        origins[rows] = lifted.origin_ego
        times[rows] = float(frame.cam_time_s[c])
        other = maps.semantics_other[c]
        if part.sem is not None:
            sem[rows] = semantic_ids(f"FrameObservation.semantics[{c}]", part.sem).numpy()
        elif other is not None:
            looked_up = sample_nearest(torch.from_numpy(other.full()), uv_px, hw).numpy()
            sem[rows] = semantic_ids(f"FrameObservation.semantics[{c}]", looked_up).numpy()
        vfm = frame.vfm[c] if use_vfm and c < len(frame.vfm) else None
        if vfm is not None:
            vfm_map = as_tensor(f"FrameObservation.vfm[{c}]", vfm, 3)
            features.append((rows, sample_features(vfm_map, uv_px, hw)))
    vfm_all = vfm_mask = None
    if features:
        width = features[0][1].shape[1]
        vfm_all = torch.zeros(n, width)
        vfm_mask = torch.zeros(n, dtype=torch.bool)
        for rows, values in features:
            vfm_all[rows] = values
            vfm_mask[rows] = True
    return PointCloud(
        points_ego=torch.from_numpy(points),
        origins_ego=torch.from_numpy(origins),
        time_s=torch.from_numpy(times),
        sem=torch.from_numpy(sem),
        vfm=vfm_all,
        vfm_mask=vfm_mask,
    )


def pseudo_points(
    frame: FrameObservation, config: SupervisionConfig, generator: torch.Generator
) -> PseudoPoints:
    """Draw and lift a frame's pseudo points (:func:`draw_frame_pixels`): uniform over all its
    valid pixels; the dynamic and voxel strategies weigh every valid pixel."""
    maps = frame_maps(frame, config.use_semantics)
    whole = config.strategy != "uniform"
    draw = draw_frame_pixels(
        maps.depth,
        [k.double().numpy() for k in maps.intrinsics],
        config.points_per_frame,
        generator,
        max_depth_m=config.max_depth_m,
        semantics=maps.semantics_same,
        whole=whole,
    )
    parts = draw.surface
    labelled = all(p.sem is not None or maps.semantics_other[p.camera] is None for p in parts)
    if config.strategy == "dynamic" and labelled:
        # weigh by the labels read with the pixels, then lift only the chosen ones (the same
        # draw as lifting everything and subsampling: the same keys over the same order)
        parts = _weighted_choice(parts, config, generator)
        whole = False
    surface = lift_frame_pixels(frame, parts, maps, config.use_vfm)
    if whole and len(surface):
        surface = subsample(
            surface,
            config.points_per_frame,
            strategy=config.strategy,
            dynamic_factor=config.dynamic_factor,
            generator=generator,
        )
    surface_px, far_px = draw.estimated_counts()
    free = PointCloud.empty()
    if config.free_space_rays and draw.far_seen:
        far = lift_frame_pixels(frame, draw.far, maps, config.use_vfm)
        ray = far.points_ego - far.origins_ego
        length_m = (
            config.max_depth_m if config.free_ray_length_m is None else config.free_ray_length_m
        )
        scale = (min(length_m, config.max_depth_m) / ray.norm(dim=1)).unsqueeze(1)
        free = replace(far, points_ego=far.origins_ego + ray * scale)
    return PseudoPoints(surface, free, surface_px, far_px)


def _weighted_choice(
    parts: list[CameraPixels], config: SupervisionConfig, generator: torch.Generator
) -> list[CameraPixels]:
    """``points_per_frame`` of ``parts`` by the dynamic strategy's weights, in order."""
    ids = [
        semantic_ids(f"FrameObservation.semantics[{p.camera}]", p.sem)
        if p.sem is not None
        else torch.full((len(p),), -1, dtype=torch.int64)
        for p in parts
    ]
    sem = torch.cat(ids) if ids else torch.empty(0, dtype=torch.int64)
    if sem.numel() <= config.points_per_frame:
        return parts
    keep = np.zeros(sem.numel(), dtype=bool)
    index = weighted_indices(sem, config.points_per_frame, config.dynamic_factor, generator)
    keep[index.numpy()] = True
    return select_parts(parts, keep)


def pseudo_depth_targets(
    frame: FrameObservation,
    input_intrinsics: Float[Tensor, "n_cams 3 3"],
    input_hw: tuple[int, int],
    stride: int,
    max_range_m: float | None = None,
) -> Float[Tensor, "n_cams h w"]:
    """Depth targets of the input cameras from every pixel of their own pseudo depth maps.

    Args:
        frame: the input frame.
        input_intrinsics: ``(n, 3, 3)`` of the network input images, px.
        input_hw: network input ``(H, W)``, px.
        stride: input pixels per depth-target cell.
        max_range_m: pixels whose ray is longer give none (else they train the infinity bin).

    Returns:
        ``(n, H // stride, W // stride)`` depth in metres, 0 = none.
    """
    maps = frame_maps(frame, use_semantics=False)
    return map_depth_targets(
        [None if d is None else d.full() for d in maps.depth],
        torch.stack(maps.intrinsics),
        input_intrinsics,
        input_hw,
        stride=stride,
        max_range_m=max_range_m,
    )
