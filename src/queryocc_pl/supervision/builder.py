"""Dataset-agnostic assembly of one sample's supervision from its temporal window.

Every datamodule (nuScenes, AV2, nuPlan, simtown) turns the frames of a window into
:class:`FrameObservation`s — calibration and poses already expressed in ego t0, plus whatever
pseudo-labels and lidar the dataset has — and :func:`build_supervision` does the rest the same
way for all of them: draw each frame's pseudo points uniformly from all its valid pixels and lift
them (``pixel_draw``), label lidar by camera projection with min-depth filtering and subsample it,
generate the balanced 4D queries and the depth-bin targets of the input cameras. Keeping this in
one place is what makes mixed datasets behave identically.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.classes import UNKNOWN_TRAIN_ID
from queryocc_pl.errors import ConfigError, QueryOccInputError
from queryocc_pl.geometry import scale_crop_intrinsics
from queryocc_pl.geometry.strides import FEATURE_STRIDES
from queryocc_pl.pixel_maps import PixelMap, RasterPixelMap
from queryocc_pl.supervision import (
    DEFAULT_DELTA_M,
    PointCloud,
    depth_targets,
    free_space_queries,
    generate_queries,
    label_lidar_points,
    subsample,
)
from queryocc_pl.supervision.depth_targets import map_depth_targets
from queryocc_pl.supervision.image_sampling import (
    as_tensor,
    sample_features,
    sample_nearest,
    semantic_ids,
)
from queryocc_pl.supervision.label_noise import PseudoLabelNoise
from queryocc_pl.supervision.lidar_source import (
    DEFAULT_MIN_DEPTH_MARGIN_M,
    DEFAULT_NEIGHBOURHOOD_PX,
)
from queryocc_pl.supervision.pixel_draw import (
    CameraPixels,
    draw_frame_pixels,
    normalised_coords,
    select_parts,
)
from queryocc_pl.supervision.render_rays import RenderRays, draw_render_rays
from queryocc_pl.supervision.subsample import weighted_indices

SupervisionSource = Literal["pseudo", "lidar", "union"]


@dataclass(frozen=True)
class SupervisionConfig:
    """How a sample's queries are made (paper sec. 3.2 and the supplement).

    Attributes:
        source: ``pseudo`` (lifted depth maps + semantic pseudo-labels, the camera-only QueryOcc),
            ``lidar`` (lidar labelled by camera projection), or ``union`` (QueryOcc+).
        offsets: frame offsets of the temporal window (keyframes; 0 = the input frame).
        points_per_frame: points kept per frame and source: pseudo points drawn uniformly from all
            valid pixels of the frame's cameras (every pixel with a strategy other than uniform),
            lidar points subsampled from the sweep; ``union`` takes up to this many of each.
        strategy: ``uniform`` (default), ``dynamic`` (up-weight dynamic classes by
            ``dynamic_factor``) or ``voxel`` (uniform over 0.4 m voxels).
        n_queries: queries per sample (half free, half occupied).
        delta_m: length of the occupied buffer behind each point.
        max_range_m: no query beyond this |x| or |y| (the paper's short-range LCS rows: "far
            away queries are excluded"): negatives fall only on the part of each ray inside the
            square, positives only on the part of each buffer inside it, so far points still
            give their near free space; the count stays ``n_queries`` (free-space rays keep
            their pixel share of the negatives). Depth targets are not affected.
        min_depth_margin_m, neighbourhood_px: the lidar min-depth filter.
        max_depth_m: the supervised range along a ray: pseudo depth beyond it (the sky, where a
            metric-depth model returns its far limit) is no surface.
        free_space_rays: rays whose pseudo depth lies beyond ``max_depth_m`` still observed free
            space: they give negatives up to ``max_depth_m`` (their share of the negatives equals
            their share of the window's pixels, estimated from the draw) and no positive. Off =
            such pixels give no queries. Not in the paper (``configs/queryocc_extended.yaml``).
        far_depth_targets: pixels beyond ``max_depth_m`` are depth targets of the input cameras
            at their own (far) depth, so they train the depth head's infinity bin. Off = they
            give no depth target. Not in the paper (``configs/queryocc_extended.yaml``).
        free_ray_length_m: where free-space rays end (default ``max_depth_m``); a shorter length
            concentrates their negatives in the evaluated volume (+-40 m) instead of the far sky.
        negative_sampling: ``ray`` (the paper: negatives uniform along each ray) or ``volume``
            (uniform in the swept volume, more negatives in far free space).
        use_semantics: take semantic labels from the cache when it has them.
        use_vfm: take VFM features from the cache when it has them.
        depth_stride: input pixels per depth-target cell; must equal the network's
            ``encoder.feature_stride`` (16, or 8 for a denser frustum at small inputs).
        render_rays: camera rays per sample for the rendering supervision
            (``model.init_args.supervision_mode: rendering``), drawn from the pseudo points
            (:mod:`.render_rays`); 0 = none (the query modes do not use them).
        inverse_depth_noise_std: std (1/m) of Gaussian noise added to the pseudo depth's inverse
            at load time (the supplement's pseudo-label noise ablation: 1e-3, 5e-3, 1e-2); 0 =
            off. Queries and depth targets both see it (:mod:`.label_noise`).
        label_flip_fraction: share of the known semantic pixels flipped at load time to another
            trained class (the ablation: 0.05, 0.1, 0.2); 0 = off.
    """

    source: SupervisionSource = "pseudo"
    offsets: tuple[int, ...] = (-3, -2, -1, 0, 1, 2, 3)
    points_per_frame: int = 30_000
    strategy: Literal["uniform", "dynamic", "voxel"] = "uniform"
    dynamic_factor: float = 2.0
    n_queries: int = 800_000
    delta_m: float = DEFAULT_DELTA_M
    max_range_m: float | None = None
    min_depth_margin_m: float = DEFAULT_MIN_DEPTH_MARGIN_M
    neighbourhood_px: int = DEFAULT_NEIGHBOURHOOD_PX
    max_depth_m: float = 180.0
    free_space_rays: bool = True
    far_depth_targets: bool = True
    free_ray_length_m: float | None = None
    negative_sampling: Literal["ray", "volume"] = "ray"
    use_semantics: bool = True
    use_vfm: bool = False
    depth_stride: int = 16
    render_rays: int = 0
    inverse_depth_noise_std: float = 0.0
    label_flip_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.render_rays < 0:
            raise ConfigError(f"supervision.render_rays must be >= 0, got {self.render_rays}")
        if self.render_rays and self.source == "lidar":
            raise ConfigError(
                f"supervision.source 'lidar' conflicts with supervision.render_rays "
                f"{self.render_rays}: rendering rays are camera pixels drawn from the pseudo "
                "points, which the lidar source has none of; set render_rays: 0 (the query "
                "modes do not use them) or source 'pseudo' / 'union'"
            )
        if self.source not in ("pseudo", "lidar", "union"):
            raise ConfigError(
                f"supervision.source must be pseudo, lidar or union, got {self.source!r}"
            )
        if 0 not in self.offsets:
            raise ConfigError(
                f"supervision.offsets must contain 0 (the input frame), got {self.offsets}"
            )
        if self.points_per_frame < 1 or self.n_queries < 2:
            raise ConfigError("supervision.points_per_frame must be >= 1 and n_queries >= 2")
        if self.depth_stride not in FEATURE_STRIDES:
            raise ConfigError(
                f"supervision.depth_stride must be {' or '.join(map(str, FEATURE_STRIDES))} (the "
                f"encoder's feature_stride), got {self.depth_stride}"
            )
        if self.max_range_m is not None and not self.max_range_m > 0:
            raise ConfigError(
                f"supervision.max_range_m must be > 0 or null, got {self.max_range_m}"
            )
        if not self.inverse_depth_noise_std >= 0:
            raise ConfigError(
                "supervision.inverse_depth_noise_std must be >= 0 (1/m), got "
                f"{self.inverse_depth_noise_std}"
            )
        if not 0 <= self.label_flip_fraction <= 1:
            raise ConfigError(
                f"supervision.label_flip_fraction must be in [0, 1], got {self.label_flip_fraction}"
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
        depth_m, semantics: per camera a pseudo-label map (any resolution): an ``(h, w)`` array
            or a :class:`~queryocc_pl.pixel_maps.PixelMap` (the cache's opened entries, read
            by windows), or None. Semantics read at the drawn pixels need the depth's size;
            another size is looked up by position.
        vfm: per camera ``(h, w, f)`` features or None.
        lidar_points: ``(p, 3)`` lidar points in ego t0, or None.
        lidar_origin: ``(3,)`` or ``(p, 3)`` lidar origin(s) in ego t0.
        lidar_time_s: the sweep's time minus t0.
    """

    time_s: float
    ego_SE3_cam: Tensor
    intrinsics: Tensor
    image_hw: list[tuple[int, int]]
    cam_time_s: Tensor
    depth_m: list[np.ndarray | PixelMap | None] = field(default_factory=list)
    semantics: list[np.ndarray | PixelMap | None] = field(default_factory=list)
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
    render: RenderRays | None = None  # with ``render_rays``


#: reads only the depth maps of a frame
_DEPTH_ONLY = SupervisionConfig(use_semantics=False)


def _map_intrinsics(
    intrinsics: Tensor, image_hw: tuple[int, int], map_hw: tuple[int, int]
) -> Tensor:
    """Intrinsics of a map stored at ``map_hw`` for an image of ``image_hw``."""
    return scale_crop_intrinsics(intrinsics, map_hw[1] / image_hw[1], map_hw[0] / image_hw[0])


def _as_pixel_map(name: str, value: object) -> PixelMap | None:
    """A frame's map entry as a :class:`PixelMap` (arrays and tensors are wrapped)."""
    if value is None:
        return None
    if isinstance(value, Tensor):
        value = value.cpu().numpy()
    if isinstance(value, np.ndarray):
        if value.ndim != 2:  # the cache reader checks its entries; this guards other callers
            raise ValueError(f"{name}: expected a (h, w) map, got shape {tuple(value.shape)}")
        return RasterPixelMap(value)
    return value  # type: ignore[return-value]


@dataclass
class PseudoPoints:
    """One frame's pseudo points: the supervised surface (at most ``points_per_frame``), the
    free-space rays (truncated at ``free_ray_length_m``) and the estimated pixel counts."""

    surface: PointCloud
    free: PointCloud
    surface_px: float
    far_px: float


def _lift(
    frame: FrameObservation,
    pixels: list[CameraPixels],
    maps: list[PixelMap | None],
    map_intrinsics: list[Tensor],
    other_semantics: list[PixelMap | None],
    config: SupervisionConfig,
) -> PointCloud:
    """Lift drawn pixels (per camera) with their labels and features, into one cloud.

    The pinhole lift of ``pseudo_source.lift_depth_map`` (pixel centres, z-depth, camera -> ego),
    written out in numpy over each camera's pixels: this runs ~84 times per sample, where the
    per-call overhead of small torch ops and of a validated cloud per camera would dominate.
    """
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
        hw = maps[c].hw  # type: ignore[union-attr]
        row, col, x_n, y_n = normalised_coords(part.pixel, hw, map_intrinsics[c].numpy())
        uv_px = torch.from_numpy(np.stack([col + 0.5, row + 0.5], axis=1).astype(np.float32))
        z = part.depth_m
        pose = frame.ego_SE3_cam[c].numpy().astype(np.float32)
        cam = np.stack([x_n * z, y_n * z, z], axis=1)
        points[rows] = cam @ pose[:3, :3].T + pose[:3, 3]
        origins[rows] = pose[:3, 3]
        times[rows] = float(frame.cam_time_s[c])
        if part.sem is not None:
            sem[rows] = semantic_ids(f"FrameObservation.semantics[{c}]", part.sem).numpy()
        elif other_semantics[c] is not None:
            labels = torch.from_numpy(other_semantics[c].full())  # type: ignore[union-attr]
            looked_up = sample_nearest(labels, uv_px, hw).numpy()
            sem[rows] = semantic_ids(f"FrameObservation.semantics[{c}]", looked_up).numpy()
        vfm = frame.vfm[c] if config.use_vfm and c < len(frame.vfm) else None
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


def _frame_maps(
    frame: FrameObservation, config: SupervisionConfig
) -> tuple[list[PixelMap | None], list[Tensor], list[PixelMap | None], list[PixelMap | None]]:
    """Per camera: depth map, its intrinsics, semantics of the depth's size (read at the drawn
    pixels) and semantics of another size (looked up by position)."""
    n_cams = frame.ego_SE3_cam.shape[0]
    depth, intrinsics, same, other = [], [], [], []
    for i in range(n_cams):
        d = _as_pixel_map(
            f"FrameObservation.depth_m[{i}]", frame.depth_m[i] if i < len(frame.depth_m) else None
        )
        sem = None
        if config.use_semantics and i < len(frame.semantics):
            sem = _as_pixel_map(f"FrameObservation.semantics[{i}]", frame.semantics[i])
        depth.append(d)
        intrinsics.append(
            frame.intrinsics[i]
            if d is None
            else _map_intrinsics(frame.intrinsics[i], frame.image_hw[i], d.hw)
        )
        co_indexed = sem is not None and d is not None and sem.hw == d.hw
        same.append(sem if co_indexed else None)
        other.append(None if co_indexed else sem)
    return depth, intrinsics, same, other


def pseudo_points(
    frame: FrameObservation, config: SupervisionConfig, generator: torch.Generator
) -> PseudoPoints:
    """Draw and lift a frame's pseudo points (:func:`draw_frame_pixels`): uniform over all its
    valid pixels; the dynamic and voxel strategies weigh every valid pixel."""
    depth, intrinsics, same, other = _frame_maps(frame, config)
    whole = config.strategy != "uniform"
    draw = draw_frame_pixels(
        depth,
        [k.double().numpy() for k in intrinsics],
        config.points_per_frame,
        generator,
        max_depth_m=config.max_depth_m,
        semantics=same,
        whole=whole,
    )
    parts = draw.surface
    labelled = all(p.sem is not None or other[p.camera] is None for p in parts)
    if config.strategy == "dynamic" and labelled:
        # weigh by the labels read with the pixels, then lift only the chosen ones (the same
        # draw as lifting everything and subsampling: the same keys over the same order)
        parts = _weighted_choice(parts, config, generator)
        whole = False
    surface = _lift(frame, parts, depth, intrinsics, other, config)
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
        far = _lift(frame, draw.far, depth, intrinsics, other, config)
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


def _input_depth_targets(
    frame: FrameObservation,
    input_intrinsics: Tensor,
    input_hw: tuple[int, int],
    stride: int,
    max_range_m: float | None = None,
) -> Tensor:
    """Depth targets of the input cameras from every pixel of their own pseudo depth maps; with
    ``max_range_m``, pixels whose ray is longer give none (else they train the infinity bin)."""
    depth, intrinsics, _, _ = _frame_maps(frame, _DEPTH_ONLY)
    return map_depth_targets(
        [None if d is None else d.full() for d in depth],
        torch.stack(intrinsics),
        input_intrinsics,
        input_hw,
        stride=stride,
        max_range_m=max_range_m,
    )


def lidar_cloud(frame: FrameObservation, config: SupervisionConfig) -> PointCloud:
    """``frame``'s lidar points (``lidar_points``, ``lidar_origin``, ``lidar_time_s``) labelled by
    projection into its cameras' semantic / VFM maps (as ``config`` uses them), or empty."""
    if frame.lidar_points is None or frame.lidar_points.shape[0] == 0:
        return PointCloud.empty()
    semantics = None
    if config.use_semantics and any(s is not None for s in frame.semantics):
        maps = [
            _as_pixel_map(f"FrameObservation.semantics[{i}]", s)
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
            noise.depth(_as_pixel_map(f"FrameObservation.depth_m[{c}]", m), f, c)
            for c, m in enumerate(frame.depth_m)
        ]  # type: ignore[misc]
        frame.semantics = [
            noise.labels(_as_pixel_map(f"FrameObservation.semantics[{c}]", m), f, c)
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
    frames = _with_label_noise(frames, config, generator)
    per_frame: list[PointCloud] = []
    pseudo_surfaces: list[PointCloud] = []  # the render rays' pixels
    free_rays: list[PointCloud] = []
    surface_px = far_px = 0.0
    lidar_depth: PointCloud | None = None
    for f, frame in enumerate(frames):
        if config.uses_pseudo:
            pseudo = pseudo_points(frame, config, generator)
            per_frame.append(pseudo.surface)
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
        # negatives are first in `targets`; free-space rays take their pixel share of them
        n_free = round((config.n_queries // 2) * far_px / max(far_px + surface_px, 1.0))
        if n_free > 0:
            queries = queries.clone()
            queries[:n_free] = free_space_queries(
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
        depth = _input_depth_targets(frames[current], input_intrinsics, input_hw, stride, far)
    render = None
    if config.render_rays:
        render = draw_render_rays(PointCloud.concat(pseudo_surfaces), config.render_rays, generator)
    return SupervisionTargets(
        render=render,
        queries=queries,
        occ=targets.occ,
        sem=targets.sem,
        depth=depth,
        vfm=targets.vfm,
        vfm_mask=targets.vfm_mask,
        num_points=len(cloud),
    )
