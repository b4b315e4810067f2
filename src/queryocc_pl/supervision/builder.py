"""Dataset-agnostic assembly of one sample's supervision from its temporal window.

Every datamodule (nuScenes, AV2, nuPlan, simtown) turns the frames of a window into
:class:`~queryocc_pl.supervision.frame.FrameObservation`s — calibration and poses already
expressed in ego t0, plus whatever pseudo-labels and lidar the dataset has — and
:func:`build_supervision` does the rest the same way for all of them: the pseudo-point source
draws each frame's pseudo points uniformly from all its valid pixels and lifts them
(:mod:`.pseudo_points`), the lidar source labels lidar by camera projection with min-depth
filtering (:mod:`.lidar_points`) and the builder subsamples it, generates the balanced 4D queries
and the depth-bin targets of the input cameras. Keeping this in one place is what makes mixed
datasets behave identically.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor

from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.supervision import (
    PointCloud,
    depth_targets,
    free_space_queries,
    generate_queries,
    subsample,
)
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.depth_rays import draw_depth_rays
from queryocc_pl.supervision.frame import FrameObservation, as_pixel_map
from queryocc_pl.supervision.label_noise import PseudoLabelNoise
from queryocc_pl.supervision.lidar_points import lidar_cloud
from queryocc_pl.supervision.pseudo_points import pseudo_depth_targets, pseudo_points
from queryocc_pl.supervision.render_rays import RenderRays, draw_render_rays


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
    render: RenderRays | None = None  # with ``render_rays``
    depth_rays: Tensor | None = None  # with ``depth_rays`` (evaluation)


def _with_label_noise(
    frames: list[FrameObservation], config: SupervisionConfig, generator: torch.Generator
) -> list[FrameObservation]:
    """``frames`` with ``config``'s pseudo-label noise on their depth and semantic maps, keyed by
    the generator's seed (read, not drawn from: the pixels drawn are the noiseless ones)."""
    if config.inverse_depth_noise_std <= 0 and config.label_flip_fraction <= 0:
        return frames
    noise = PseudoLabelNoise(
        config.inverse_depth_noise_std, config.label_flip_fraction, generator.initial_seed()
    )
    noisy = []
    for f, frame in enumerate(frames):
        frame = copy.copy(frame)  # a shallow copy: the caller's frame keeps its maps
        frame.depth_m = [
            noise.depth(as_pixel_map(f"FrameObservation.depth_m[{c}]", m), f, c)
            for c, m in enumerate(frame.depth_m)
        ]  # type: ignore[misc]
        frame.semantics = [
            noise.labels(as_pixel_map(f"FrameObservation.semantics[{c}]", m), f, c)
            for c, m in enumerate(frame.semantics)
        ]  # type: ignore[misc]
        noisy.append(frame)
    return noisy


def build_supervision(
    frames: list[FrameObservation],
    current: int,
    input_ego_SE3_cam: Tensor,
    input_intrinsics: Tensor,
    input_hw: tuple[int, int],
    config: SupervisionConfig,
    generator: torch.Generator,
    where: str = "sample",
    depth_rays: int = 0,
) -> SupervisionTargets:
    """Queries, targets and depth targets of one sample.

    Args:
        frames: the window's frames (any order); ``frames[current]`` is the input frame.
        input_ego_SE3_cam, input_intrinsics: ``(n, 4, 4)``, ``(n, 3, 3)`` of the network input
            images (after resize/crop), for the depth targets.
        input_hw: network input ``(H, W)``; depth targets are at ``config.depth_stride``.
        where: names the sample in error messages.
        depth_rays: with > 0 (evaluation), also this many rays of the input frame's lidar (else
            pseudo) points for the depth figures (:mod:`.depth_rays`; its own generator).

    Raises:
        ValueError: when the window yields no supervision point at all.
    """
    frames = _with_label_noise(frames, config, generator)
    per_frame: list[PointCloud] = []
    pseudo_surfaces: list[PointCloud] = []  # the render rays' pixels
    free_rays: list[PointCloud] = []
    surface_px = far_px = 0.0
    lidar_depth: PointCloud | None = None
    pseudo_current = PointCloud.empty()
    for f, frame in enumerate(frames):
        if config.uses_pseudo:
            pseudo = pseudo_points(frame, config, generator)
            per_frame.append(pseudo.surface)
            if f == current:
                pseudo_current = pseudo.surface
            pseudo_surfaces.append(pseudo.surface)
            surface_px += pseudo.surface_px
            far_px += pseudo.far_px
            if len(pseudo.free):
                free_rays.append(pseudo.free)
        if config.uses_lidar:
            lidar = lidar_cloud(frame, config)
            if f == current:
                lidar_depth = lidar
            if len(lidar):
                per_frame.append(
                    subsample(
                        lidar,
                        config.points_per_frame,
                        strategy=config.strategy,
                        dynamic_factor=config.dynamic_factor,
                        generator=generator,
                    )
                )
    per_frame = [cloud for cloud in per_frame if len(cloud)]
    if not per_frame:
        raise QueryOccInputError(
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
        # free-space rays take their pixel share of the negatives: the first of those rows
        n_free = round(targets.n_negatives * far_px / max(far_px + surface_px, 1.0))
        if n_free > 0:
            free_rows = slice(targets.negatives.start, targets.negatives.start + n_free)
            queries = queries.clone()
            queries[free_rows] = free_space_queries(
                PointCloud.concat(free_rays),
                n_free,
                generator,
                config.negative_sampling,
                config.max_range_m,
            )
    n_cams = input_ego_SE3_cam.shape[0]
    stride = config.depth_stride
    # The paper supervises depth with lidar when lidar is a source, else with pseudo depth.
    if config.uses_lidar:
        if lidar_depth is not None and len(lidar_depth):
            depth = depth_targets(
                lidar_depth.points_ego, input_ego_SE3_cam, input_intrinsics, input_hw, stride
            )
        else:
            depth = torch.zeros(n_cams, input_hw[0] // stride, input_hw[1] // stride)
    else:
        far = None if config.far_depth_targets else config.max_depth_m
        depth = pseudo_depth_targets(frames[current], input_intrinsics, input_hw, stride, far)
    render = None
    if config.render_rays:
        render = draw_render_rays(PointCloud.concat(pseudo_surfaces), config.render_rays, generator)
    eval_rays = None
    if depth_rays:
        with_lidar = config.uses_lidar and lidar_depth is not None and len(lidar_depth) > 0
        sensor = lidar_depth if with_lidar and lidar_depth is not None else pseudo_current
        eval_rays = draw_depth_rays(sensor, depth_rays, generator.initial_seed())
    return SupervisionTargets(
        render=render,
        depth_rays=eval_rays,
        queries=queries,
        occ=targets.occ,
        sem=targets.sem,
        depth=depth,
        vfm=targets.vfm,
        vfm_mask=targets.vfm_mask,
        num_points=len(cloud),
    )
