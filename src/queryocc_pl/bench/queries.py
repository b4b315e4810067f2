"""``queryocc-bench queries``: the per-sample cost of the supervision builder training runs.

Times :func:`queryocc_pl.supervision.builder.build_supervision`, the function every dataset's
``__getitem__`` calls, on a synthetic window of ``FrameObservation`` s with realistic geometry:
a ground plane and box-shaped cars and buildings, seen by a ring of 6 cameras 1.6 m above the
ground from an ego driving at 10 m/s with a gentle turn (2 Hz keyframes). Every camera of every
frame has a pseudo depth map and a semantic map at ``--map-size`` (rendered at 1/``--render-scale``
and repeated up to it, so that building the window stays quick; sky pixels get a far depth, as a
metric-depth network gives, and become free-space rays). The builder draws
``--points-per-frame`` of each frame's valid pixels (uniformly over all cameras,
``supervision.pixel_draw``) and lifts them, draws ``--queries`` 4D queries and pools the depth
targets of the 224 x 704 input from the input frame's whole maps (paper defaults: 7 frames, 30k points, 800k queries, stride 16). Building the
window is not timed. With ``--layout shuffled`` (the default, as the default cache) the maps are
written to a temporary pseudo-label cache and the builder gets its opened entries, so it reads
the drawn pixels' windows and the input frame's depth maps from the files (page cache), as in
training; ``--layout raster`` hands it in-memory arrays (a version-1 cache after reading). ``peak_mem_mb`` is the process's peak resident set size (torch's own footprint
included).
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import tempfile
import time
from typing import Any, Final

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.classes import TRAIN_CLASS_NAMES
from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache
from queryocc_pl.geometry import (
    scale_crop_intrinsics,
    se3_compose,
    se3_from_rotation_translation,
    se3_inverse,
)
from queryocc_pl.supervision.builder import build_supervision
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.frame import FrameObservation
from queryocc_pl.supervision.queries import DEFAULT_DELTA_M

CAMERA_HEIGHT_M: Final[float] = 1.6
EGO_SPEED_MPS: Final[float] = 10.0
YAW_RATE_RADPS: Final[float] = 0.05
FRAME_PERIOD_S: Final[float] = 0.5
#: the depth a metric-depth network returns for the sky (beyond ``max_depth_m``: free space)
SKY_DEPTH_M: Final[float] = 300.0
INPUT_HW: Final[tuple[int, int]] = (224, 704)
N_CAMERAS: Final[int] = 6
SKY_LABEL: Final[int] = 255
_DRIVEABLE: Final[int] = TRAIN_CLASS_NAMES.index("driveable_surface")
_CAR: Final[int] = TRAIN_CLASS_NAMES.index("car")
_MANMADE: Final[int] = TRAIN_CLASS_NAMES.index("manmade")


def yaw_matrix(yaw_rad: float) -> Tensor:
    """``(3, 3)`` rotation about +z, float64."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def make_boxes(generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
    """Axis-aligned boxes in the global frame: 24 cars near the road, 16 buildings beside it.

    Returns:
        ``lower (k, 3)``, ``upper (k, 3)`` corners in metres, and ``label (k,)`` trained ids.
    """
    n_cars, n_buildings = 24, 16
    # Cars in the neighbouring lanes (|y| in [2.5, 8] m), never on the ego's own lane.
    car_side = torch.where(torch.rand(n_cars, generator=generator) < 0.5, -1.0, 1.0)
    car_x = torch.rand(n_cars, generator=generator) * 90.0 - 20.0
    car_y = car_side * (2.5 + 5.5 * torch.rand(n_cars, generator=generator)) - 0.95
    car_xy = torch.stack([car_x, car_y], dim=1)
    car_size = torch.tensor([4.5, 1.9, 1.6])
    car_lower = torch.cat([car_xy, torch.zeros(n_cars, 1)], dim=1)
    side = torch.where(torch.rand(n_buildings, generator=generator) < 0.5, -1.0, 1.0)
    bx = torch.rand(n_buildings, generator=generator) * 120.0 - 40.0
    by = side * (14.0 + 6.0 * torch.rand(n_buildings, generator=generator))
    b_size = torch.stack(
        [
            8.0 + 8.0 * torch.rand(n_buildings, generator=generator),
            6.0 + torch.zeros(n_buildings),
            4.0 + 8.0 * torch.rand(n_buildings, generator=generator),
        ],
        dim=1,
    )
    b_lower = torch.stack([bx, by - 3.0, torch.zeros(n_buildings)], dim=1)
    lower = torch.cat([car_lower, b_lower]).double()
    upper = torch.cat([car_lower + car_size, b_lower + b_size]).double()
    label = torch.cat([torch.full((n_cars,), _CAR), torch.full((n_buildings,), _MANMADE)]).long()
    return lower, upper, label


def cast_depth(
    origin_global: Tensor, directions: Tensor, boxes: tuple[Tensor, Tensor, Tensor]
) -> tuple[Tensor, Tensor]:
    """First hit of each ray with the ground plane z = 0 or a box (slab test), float64.

    Args:
        origin_global: ``(3,)`` the camera centre.
        directions: ``(r, 3)`` ray directions whose camera-z component is 1, so that the ray
            parameter of a hit is its z-depth.

    Returns:
        ``depth_m (r,)`` (``SKY_DEPTH_M`` where nothing is hit) and ``label (r,)`` trained ids
        (``SKY_LABEL`` for the sky).
    """
    lower, upper, box_label = boxes
    dz = directions[:, 2]
    t_ground = torch.where(dz < -1e-9, -origin_global[2] / dz.clamp(max=-1e-9), math.inf)
    inv = 1.0 / torch.where(directions.abs() < 1e-9, 1e-9, directions)
    t1 = (lower.unsqueeze(0) - origin_global) * inv.unsqueeze(1)  # (r, k, 3)
    t2 = (upper.unsqueeze(0) - origin_global) * inv.unsqueeze(1)
    t_near = torch.minimum(t1, t2).amax(dim=-1)
    t_far = torch.maximum(t1, t2).amin(dim=-1)
    hits_box = (t_far >= t_near) & (t_near > 0)
    t_box_min, box_index = torch.where(hits_box, t_near, math.inf).min(dim=1)
    use_box = t_box_min < t_ground
    t_hit = torch.where(use_box, t_box_min, t_ground)
    label = torch.where(use_box, box_label[box_index], _DRIVEABLE)
    sky = ~torch.isfinite(t_hit) | (t_hit > SKY_DEPTH_M)
    return torch.where(sky, SKY_DEPTH_M, t_hit), torch.where(sky, SKY_LABEL, label)


def make_cameras(image_hw: tuple[int, int], n_cameras: int = N_CAMERAS) -> tuple[Tensor, Tensor]:
    """A ring of cameras (70 deg horizontal field of view each): ``ego_SE3_cam (n, 4, 4)`` and
    ``intrinsics (n, 3, 3)`` of images of ``image_hw``, float32."""
    # Camera axes (x right, y down, z forward) of a forward-looking camera, in the ego frame.
    ego_R_cam_front = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    rotations = torch.stack(
        [
            yaw_matrix(2 * math.pi * k / n_cameras).float() @ ego_R_cam_front
            for k in range(n_cameras)
        ]
    )
    translations = torch.tensor([0.0, 0.0, CAMERA_HEIGHT_M]).expand(n_cameras, 3)
    h, w = image_hw
    fx = 0.5 * w / math.tan(math.radians(35.0))
    intrinsics = torch.tensor([[fx, 0.0, w / 2], [0.0, fx, h / 2], [0.0, 0.0, 1.0]])
    return se3_from_rotation_translation(rotations, translations), intrinsics.expand(
        n_cameras, 3, 3
    ).clone()


def global_SE3_ego_at(time_s: float) -> Tensor:  # noqa: N802 (frame-named transform)
    """The synthetic ego's pose at ``time_s`` (10 m/s, yaw rate 0.05 rad/s), float64."""
    yaw = YAW_RATE_RADPS * time_s
    position = torch.tensor(
        [EGO_SPEED_MPS * time_s, 0.5 * EGO_SPEED_MPS * YAW_RATE_RADPS * time_s**2, 0.0],
        dtype=torch.float64,
    )
    return se3_from_rotation_translation(yaw_matrix(yaw), position)


def make_window(
    n_frames: int,
    map_hw: tuple[int, int],
    render_scale: int = 4,
    seed: int = 0,
) -> list[FrameObservation]:
    """The window of ``n_frames`` keyframes around the middle one, geometry in its ego frame.

    Each camera's depth and semantic maps are ray cast at ``map_hw / render_scale`` and repeated
    up to ``map_hw`` (float16 depth and uint8 ids, as the cache stores them).
    """
    generator = torch.Generator().manual_seed(seed)
    boxes = make_boxes(generator)
    render_hw = (map_hw[0] // render_scale, map_hw[1] // render_scale)
    ego_SE3_cam, intrinsics = make_cameras(map_hw)
    render_K = scale_crop_intrinsics(intrinsics[0], 1.0 / render_scale, 1.0 / render_scale)
    rows, cols = torch.meshgrid(
        torch.arange(render_hw[0], dtype=torch.float64) + 0.5,
        torch.arange(render_hw[1], dtype=torch.float64) + 0.5,
        indexing="ij",
    )
    k = render_K.double()
    dirs_cam = torch.stack(
        [(cols - k[0, 2]) / k[0, 0], (rows - k[1, 2]) / k[1, 1], torch.ones_like(rows)], dim=-1
    ).reshape(-1, 3)
    t0 = n_frames // 2
    ego_t0_SE3_global = se3_inverse(global_SE3_ego_at(0.0))
    frames = []
    for i in range(n_frames):
        time_s = (i - t0) * FRAME_PERIOD_S
        global_SE3_cam = se3_compose(global_SE3_ego_at(time_s), ego_SE3_cam.double())
        depth_maps, semantic_maps = [], []
        for cam in range(N_CAMERAS):
            centre = global_SE3_cam[cam, :3, 3]
            dirs_global = dirs_cam @ global_SE3_cam[cam, :3, :3].T
            # in chunks: the slab test holds (rays, boxes, 3) float64 at once
            cast = [cast_depth(centre, chunk, boxes) for chunk in dirs_global.split(16384)]
            depth = torch.cat([c[0] for c in cast]).reshape(render_hw)
            label = torch.cat([c[1] for c in cast]).reshape(render_hw)
            depth = depth.repeat_interleave(render_scale, 0).repeat_interleave(render_scale, 1)
            label = label.repeat_interleave(render_scale, 0).repeat_interleave(render_scale, 1)
            depth_maps.append(depth.numpy().astype(np.float16))
            semantic_maps.append(label.numpy().astype(np.uint8))
        frames.append(
            FrameObservation(
                time_s=time_s,
                ego_SE3_cam=se3_compose(ego_t0_SE3_global, global_SE3_cam).float(),
                intrinsics=intrinsics,
                image_hw=[map_hw] * N_CAMERAS,
                cam_time_s=torch.full((N_CAMERAS,), time_s),
                depth_m=depth_maps,
                semantics=semantic_maps,
            )
        )
    return frames


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=7, help="frames in the temporal window")
    parser.add_argument("--points-per-frame", type=int, default=30_000)
    parser.add_argument("--queries", type=int, default=800_000, help="queries per sample")
    parser.add_argument(
        "--map-size",
        type=int,
        nargs=2,
        metavar=("W", "H"),
        default=(1600, 900),
        help="pseudo-label map size per camera (nuScenes: 1600 900)",
    )
    parser.add_argument(
        "--render-scale", type=int, default=4, help="maps are ray cast at 1/scale, repeated up"
    )
    parser.add_argument("--delta-m", type=float, default=DEFAULT_DELTA_M)
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--repeats", type=int, default=10, help="timed samples (after 1 warm-up)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--layout",
        choices=["shuffled", "raster"],
        default="shuffled",
        help="shuffled: the maps are written to a temporary pseudo-label cache and opened from it, "
        "as training reads the default cache; raster: in-memory arrays (a version-1 cache, read)",
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    for flag in ("frames", "points_per_frame", "queries", "render_scale", "threads", "repeats"):
        if getattr(args, flag) < 1:
            name = flag.replace("_", "-")
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, flag)}")
    torch.set_num_threads(args.threads)
    map_hw = (int(args.map_size[1]), int(args.map_size[0]))
    frames = make_window(args.frames, map_hw, args.render_scale, seed=args.seed)
    with tempfile.TemporaryDirectory(prefix="queryocc-bench-") as folder:
        if args.layout == "shuffled":
            open_from_cache(frames, PseudoLabelCache(folder, layout="shuffled"))
        return _time_builder(args, frames, map_hw)


def open_from_cache(frames: list[FrameObservation], cache: PseudoLabelCache) -> None:
    """Write the window's maps to ``cache`` and replace them by the cache's opened entries, as
    a dataset hands them to the builder."""
    for f, frame in enumerate(frames):
        for c in range(len(frame.depth_m)):
            key = f"frame{f}/camera{c}.jpg"
            cache.write_depth(key, np.asarray(frame.depth_m[c], dtype=np.float32))
            cache.write_semantics(key, np.asarray(frame.semantics[c]))
            frame.depth_m[c] = cache.open_depth(key, frame.image_hw[c])
            frame.semantics[c] = cache.open_semantics(key, frame.image_hw[c])


def _time_builder(
    args: argparse.Namespace, frames: list[FrameObservation], map_hw: tuple[int, int]
) -> dict[str, Any]:
    t0 = args.frames // 2
    config = SupervisionConfig(
        source="pseudo",
        offsets=tuple(range(-t0, args.frames - t0)),
        points_per_frame=args.points_per_frame,
        n_queries=args.queries,
        delta_m=args.delta_m,
    )
    input_ego_SE3_cam = frames[t0].ego_SE3_cam
    scale = INPUT_HW[1] / map_hw[1], INPUT_HW[0] / map_hw[0]
    input_intrinsics = torch.stack(
        [scale_crop_intrinsics(k, scale[0], scale[1]) for k in frames[t0].intrinsics]
    )
    generator = torch.Generator().manual_seed(args.seed)
    times_ms: list[float] = []
    n_points = n_queries = 0
    for repeat in range(args.repeats + 1):
        start = time.perf_counter()
        targets = build_supervision(
            frames, t0, input_ego_SE3_cam, input_intrinsics, INPUT_HW, config, generator
        )
        if repeat > 0:  # the first run pays one-off allocation and dispatch warm-up
            times_ms.append((time.perf_counter() - start) * 1e3)
        n_points, n_queries = targets.num_points, int(targets.queries.shape[0])
        del targets
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return {
        "ms_per_sample": statistics.median(times_ms),
        "ms_min": min(times_ms),
        "queries": n_queries,
        "points": n_points,
        "frames": args.frames,
        "map_size": [map_hw[1], map_hw[0]],
        "peak_mem_mb": peak_kib / 1024.0,
        "threads": torch.get_num_threads(),
        "repeats": args.repeats,
        "layout": args.layout,
        # Transparent huge pages for large CPU tensors (env var read by torch at start-up) cut
        # the page-fault cost of the ~80 MB of fresh query targets per sample.
        "thp_alloc": os.environ.get("THP_MEM_ALLOC_ENABLE", "0"),
    }
