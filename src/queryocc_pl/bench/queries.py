"""``queryocc-bench queries``: the per-sample cost of the supervision pipeline on the CPU.

Builds a synthetic window of frames with realistic geometry (a ground plane and box-shaped cars
and buildings, ray-cast from a sensor 1.8 m above the ground, the ego driving at 10 m/s with a
gentle turn, 2 Hz keyframes), then times, per sample: per-frame subsampling to
``--points-per-frame`` (from twice as many raw points), moving every frame to ego t0,
:func:`generate_queries` and depth targets for 6 cameras at 224 x 704 / stride 16.
Scene building is not timed. ``peak_mem_mb`` is the process's peak resident set size (torch's
own footprint included); ``stage_ms`` gives the median of each stage.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import time
from typing import Any, Final

import torch
from torch import Tensor

from queryocc_pl.classes import TRAIN_CLASS_NAMES
from queryocc_pl.geometry import se3_from_rotation_translation
from queryocc_pl.supervision.depth_targets import depth_targets
from queryocc_pl.supervision.point_cloud import PointCloud
from queryocc_pl.supervision.queries import DEFAULT_DELTA_M, generate_queries
from queryocc_pl.supervision.subsample import subsample
from queryocc_pl.supervision.temporal import assemble_window

SENSOR_HEIGHT_M: Final[float] = 1.8
EGO_SPEED_MPS: Final[float] = 10.0
YAW_RATE_RADPS: Final[float] = 0.05
FRAME_PERIOD_NS: Final[int] = 500_000_000
MAX_RANGE_M: Final[float] = 100.0
IMAGE_HW: Final[tuple[int, int]] = (224, 704)
N_CAMERAS: Final[int] = 6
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


def ray_cast(
    origin_global: Tensor, directions: Tensor, boxes: tuple[Tensor, Tensor, Tensor]
) -> tuple[Tensor, Tensor, Tensor]:
    """First hit of each ray with the ground plane z = 0 or a box (slab test), float64.

    Returns:
        ``hit_m (r, 3)`` hit points, ``label (r,)`` and ``valid (r,)`` (hit within range).
    """
    lower, upper, box_label = boxes
    dz = directions[:, 2]
    t_ground = torch.where(dz < -1e-6, -origin_global[2] / dz.clamp(max=-1e-6), math.inf)
    inv = 1.0 / torch.where(directions.abs() < 1e-9, 1e-9, directions)
    t1 = (lower.unsqueeze(0) - origin_global) * inv.unsqueeze(1)  # (r, k, 3)
    t2 = (upper.unsqueeze(0) - origin_global) * inv.unsqueeze(1)
    t_near = torch.minimum(t1, t2).amax(dim=-1)
    t_far = torch.maximum(t1, t2).amin(dim=-1)
    hits_box = (t_far >= t_near) & (t_near > 0)
    t_box = torch.where(hits_box, t_near, math.inf)
    t_box_min, box_index = t_box.min(dim=1)
    use_box = t_box_min < t_ground
    t_hit = torch.where(use_box, t_box_min, t_ground)
    label = torch.where(use_box, box_label[box_index], _DRIVEABLE)
    valid = t_hit < MAX_RANGE_M
    hit = origin_global + t_hit.clamp(max=MAX_RANGE_M).unsqueeze(1) * directions
    return hit, label, valid


def make_frames(
    n_frames: int, raw_points_per_frame: int, vfm_dim: int, seed: int = 0
) -> tuple[list[PointCloud], Tensor, list[int]]:
    """A synthetic window: per-frame clouds in their own ego, ``global_SE3_ego``, timestamps.

    Returns:
        ``clouds`` (each with about ``raw_points_per_frame`` points), ``(f, 4, 4)`` float64
        poses, timestamps in nanoseconds; the keyframe is the middle frame.
    """
    generator = torch.Generator().manual_seed(seed)
    boxes = make_boxes(generator)
    clouds, poses, stamps = [], [], []
    for i in range(n_frames):
        t_s = (i - n_frames // 2) * FRAME_PERIOD_NS * 1e-9
        yaw = YAW_RATE_RADPS * t_s
        global_R_ego = yaw_matrix(yaw)
        position = torch.tensor(
            [EGO_SPEED_MPS * t_s, 0.5 * EGO_SPEED_MPS * YAW_RATE_RADPS * t_s**2, 0.0]
        )
        global_SE3_ego = se3_from_rotation_translation(global_R_ego, position.double())
        sensor_ego = torch.tensor([0.0, 0.0, SENSOR_HEIGHT_M], dtype=torch.float64)
        sensor_global = global_R_ego @ sensor_ego + position.double()
        # Oversample rays: some miss everything (up into the sky) and are dropped.
        n_rays = int(raw_points_per_frame * 1.5)
        azimuth = torch.rand(n_rays, generator=generator, dtype=torch.float64) * 2 * math.pi
        elevation = torch.deg2rad(
            torch.rand(n_rays, generator=generator, dtype=torch.float64) * 35.0 - 25.0
        )
        dirs_ego = torch.stack(
            [elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin()],
            dim=1,
        )
        dirs_global = dirs_ego @ global_R_ego.T
        # In chunks: the slab test holds (rays, boxes, 3) float64 at once.
        hits = [ray_cast(sensor_global, chunk, boxes) for chunk in dirs_global.split(8192)]
        hit_global = torch.cat([h[0] for h in hits])
        label = torch.cat([h[1] for h in hits])
        valid = torch.cat([h[2] for h in hits])
        hit_global, label = (
            hit_global[valid][:raw_points_per_frame],
            label[valid][:raw_points_per_frame],
        )
        points_ego = ((hit_global - position.double()) @ global_R_ego).float()
        p = points_ego.shape[0]
        clouds.append(
            PointCloud(
                points_ego=points_ego,
                origins_ego=sensor_ego.float().expand(p, 3).contiguous(),
                time_s=torch.zeros(p),
                sem=label,
                vfm=torch.randn(p, vfm_dim, generator=generator) if vfm_dim > 0 else None,
            )
        )
        poses.append(global_SE3_ego)
        stamps.append(1_600_000_000_000_000_000 + i * FRAME_PERIOD_NS)
    return clouds, torch.stack(poses), stamps


def make_cameras(n_cameras: int = N_CAMERAS) -> tuple[Tensor, Tensor]:
    """A ring of cameras at 224 x 704: ``ego_SE3_cam (n, 4, 4)`` and ``intrinsics (n, 3, 3)``."""
    # Camera axes (x right, y down, z forward) of a forward-looking camera, in the ego frame.
    ego_R_cam_front = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    rotations = torch.stack(
        [
            yaw_matrix(2 * math.pi * k / n_cameras).float() @ ego_R_cam_front
            for k in range(n_cameras)
        ]
    )
    translations = torch.tensor([0.0, 0.0, 1.6]).expand(n_cameras, 3)
    h, w = IMAGE_HW
    fx = 0.5 * w / math.tan(math.radians(35.0))
    intrinsics = torch.tensor([[fx, 0.0, w / 2], [0.0, fx, h / 2], [0.0, 0.0, 1.0]])
    return se3_from_rotation_translation(rotations, translations), intrinsics.expand(
        n_cameras, 3, 3
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=7, help="frames in the temporal window")
    parser.add_argument("--points-per-frame", type=int, default=30_000)
    parser.add_argument("--queries", type=int, default=800_000, help="queries per sample")
    parser.add_argument("--vfm-dim", type=int, default=16, help="VFM feature width (0 = none)")
    parser.add_argument("--delta-m", type=float, default=DEFAULT_DELTA_M)
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--repeats", type=int, default=10, help="timed samples (after 1 warm-up)")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> dict[str, Any]:
    torch.set_num_threads(args.threads)
    clouds, poses, stamps = make_frames(
        args.frames, 2 * args.points_per_frame, args.vfm_dim, seed=args.seed
    )
    ego_SE3_cam, intrinsics = make_cameras()
    t0 = args.frames // 2
    generator = torch.Generator().manual_seed(args.seed)
    stages = ("subsample", "temporal", "queries", "depth")
    stage_ms: dict[str, list[float]] = {name: [] for name in stages}
    times_ms: list[float] = []
    n_points = 0
    n_queries = 0
    for repeat in range(args.repeats + 1):
        ticks = [time.perf_counter()]
        frames = [subsample(c, args.points_per_frame, generator=generator) for c in clouds]
        ticks.append(time.perf_counter())
        window = assemble_window(frames, poses, stamps, t0)
        ticks.append(time.perf_counter())
        targets = generate_queries(window, args.queries, delta_m=args.delta_m, generator=generator)
        ticks.append(time.perf_counter())
        depth = depth_targets(frames[t0].points_ego, ego_SE3_cam, intrinsics, IMAGE_HW)
        ticks.append(time.perf_counter())
        if repeat > 0:  # the first run pays one-off allocation and dispatch warm-up
            times_ms.append((ticks[-1] - ticks[0]) * 1e3)
            for i, name in enumerate(stages):
                stage_ms[name].append((ticks[i + 1] - ticks[i]) * 1e3)
        n_points, n_queries = len(window), targets.num_queries
        del targets, depth
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return {
        "ms_per_sample": statistics.median(times_ms),
        "ms_min": min(times_ms),
        "queries": n_queries,
        "points": n_points,
        "frames": args.frames,
        "vfm_dim": args.vfm_dim,
        "peak_mem_mb": peak_kib / 1024.0,
        "threads": torch.get_num_threads(),
        "repeats": args.repeats,
        "stage_ms": {name: statistics.median(values) for name, values in stage_ms.items()},
        # Transparent huge pages for large CPU tensors (env var read by torch at start-up) cut
        # the page-fault cost of the ~80 MB of fresh query targets per sample.
        "thp_alloc": os.environ.get("THP_MEM_ALLOC_ENABLE", "0"),
    }
