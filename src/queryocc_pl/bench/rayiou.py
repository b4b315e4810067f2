"""``queryocc-bench rayiou``: RayIoU evaluation time per sample (8 origins, prediction + GT).

Grids are random but shaped like Occ3D scenes (a driveable ground layer with sidewalks, cars as
boxes, building walls and trees at the sides); the prediction is the ground truth with shifted
and dropped objects, so rays stop at realistic depths in both.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import torch

from queryocc_pl.geometry.voxel_grid import OCC3D_GRID
from queryocc_pl.metrics.rayiou import RayIoU
from queryocc_pl.metrics.rays import lidar_ray_directions

_FREE, _CAR, _ROAD, _SIDEWALK, _MANMADE, _VEGETATION = 17, 4, 11, 13, 15, 16


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument("--samples", type=int, default=5, help="timed samples (default 5)")
    parser.add_argument("--origins", type=int, default=8, help="origins per sample (default 8)")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = keep)")
    parser.add_argument("--seed", type=int, default=0)


def make_scene(generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """A (gt, pred) pair of uint8 (200, 200, 16) Occ3D label grids."""
    nx, ny, nz = OCC3D_GRID.shape
    gt = torch.full((nx, ny, nz), _FREE, dtype=torch.uint8)
    gt[:, :, 0:2] = _ROAD
    gt[:, :70, 0:3] = _SIDEWALK
    gt[:, 130:, 0:3] = _SIDEWALK
    gt[:, :40, :] = _MANMADE
    gt[:, 160:, : nz - 4] = _VEGETATION
    pred = gt.clone()

    def randint(low: int, high: int) -> int:
        return int(torch.randint(low, high, (1,), generator=generator))

    for _ in range(40):
        x, y = randint(0, nx - 12), randint(75, 120)
        box = (slice(x, x + 11), slice(y, y + 5), slice(2, 6))
        gt[box] = _CAR
        if randint(0, 10) > 0:  # 1 in 10 cars is missed; the others are found a little off
            dx, dy = randint(-1, 2), randint(-1, 2)
            pred[x + dx : x + dx + 11, y + dy : y + dy + 5, 2:6] = _CAR
    return gt, pred


def run(args: argparse.Namespace) -> dict[str, Any]:
    for flag in ("samples", "origins"):
        if getattr(args, flag) < 1:
            raise ValueError(f"--{flag} must be >= 1, got {getattr(args, flag)}")
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    generator = torch.Generator().manual_seed(args.seed)
    # A drive along x: the scene's keyframes, every 4.5 m, lidar 1.84 m above the ego origin.
    xs = torch.linspace(-16.0, 16.0, args.origins, dtype=torch.float64)
    origins = torch.stack((xs, torch.zeros_like(xs), torch.full_like(xs, 1.84)), dim=1)
    lidar_ray_directions()  # build the cached ray table outside the timing
    timings_ms = []
    metric = RayIoU().to(device)
    for _ in range(args.samples + 1):  # the first run warms up allocators / CUDA kernels
        gt, pred = make_scene(generator)
        gt, pred = gt[None].to(device), pred[None].to(device)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        metric.update(pred, gt, [origins.to(device)])
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        timings_ms.append(1e3 * (time.perf_counter() - start))
    timed = timings_ms[1:]
    result = metric.compute()
    return {
        "benchmark": "rayiou",
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch_threads": torch.get_num_threads(),
        "samples": len(timed),
        "origins_per_sample": args.origins,
        "rays_per_sample": args.origins * lidar_ray_directions().shape[0],
        "grids_per_walk": 2,
        "ms_per_sample": statistics.median(timed),
        "ms_min": min(timed),
        "ms_max": max(timed),
        "RayIoU": float(result["RayIoU"]),
    }
