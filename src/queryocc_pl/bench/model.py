"""``queryocc-bench model``: per-stage latency, memory and size of the QueryOcc network.

Builds the network of a ``configs/model/*.yaml`` file, feeds it a synthetic camera ring (random
images, a plausible 6-camera calibration scaled to ``--image-size``) and random queries inside
±40 m, and reports the median of ``--repeats`` warm runs of each stage (E, G, H, D) under
``torch.inference_mode`` (or, with ``--train-step``, a full forward + backward). On CUDA every
stage boundary is synchronised. ``peak_mem_mb`` is ``torch.cuda.max_memory_allocated`` on GPU
and the process's max resident set size on CPU (``peak_mem_kind`` says which).

``--range-sweep`` instead reports the size of one fp32 BEV tensor ``(b, c, X, Y)`` for supervised
ranges of 40 m and 200 m, with contraction (the grid is fixed: equal sizes) and without it
(cells kept at the config's high-resolution cell size: quadratic growth). No forward runs.
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.model.config import NetworkConfig, load_network_config
from queryocc_pl.model.network import QueryOccNetwork, SceneEncoding
from queryocc_pl.model.pretrained import skip_pretrained_weights
from queryocc_pl.model.splat import BEVGridSpec

DEFAULT_CONFIG = "configs/model/tiny.yaml"
SWEEP_RANGES_M = (40.0, 200.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=DEFAULT_CONFIG, help="configs/model/*.yaml file")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--queries", type=int, default=640_000, help="queries per sample")
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--image-size", type=int, nargs=2, default=[224, 704], metavar=("H", "W"))
    parser.add_argument("--cameras", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=5, help="timed warm runs")
    parser.add_argument("--warmup", type=int, default=2, help="untimed runs first")
    parser.add_argument("--bf16", action="store_true", help="bfloat16 autocast")
    parser.add_argument("--chunk-size", type=int, default=None, help="decode queries in chunks")
    parser.add_argument(
        "--train-step", action="store_true", help="time forward + backward of a simple loss"
    )
    parser.add_argument("--range-sweep", action="store_true", help="BEV memory vs range only")
    parser.add_argument("--seed", type=int, default=0)


def make_camera_ring(
    batch: int, cameras: int, image_hw_px: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Intrinsics ``(b, n, 3, 3)`` and ``ego_SE3_cam`` ``(b, n, 4, 4)`` of an evenly spaced ring.

    Cameras sit 1.6 m above the ego origin, looking horizontally outwards, with a ~70° field of
    view (nuScenes-like), the optical axis (camera z) rotated about ego z by ``2π i / n``.
    """
    height, width = image_hw_px
    focal_px = 0.5 * width / math.tan(math.radians(35.0))
    intrinsics = torch.tensor(
        [[focal_px, 0.0, 0.5 * width], [0.0, focal_px, 0.5 * height], [0.0, 0.0, 1.0]]
    )
    # Camera axes in ego: x_cam = -y_ego (right), y_cam = -z_ego (down), z_cam = x_ego (forward).
    ego_R_cam_forward = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    ego_SE3_cam = torch.eye(4).repeat(cameras, 1, 1)
    for i in range(cameras):
        yaw = 2.0 * math.pi * i / cameras
        c, s = math.cos(yaw), math.sin(yaw)
        yaw_R = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        ego_SE3_cam[i, :3, :3] = yaw_R @ ego_R_cam_forward
        ego_SE3_cam[i, :3, 3] = torch.tensor([0.0, 0.0, 1.6])
    return (
        intrinsics.expand(batch, cameras, 3, 3).clone(),
        ego_SE3_cam.expand(batch, cameras, 4, 4).clone(),
    )


def make_inputs(
    batch: int,
    cameras: int,
    image_hw_px: tuple[int, int],
    n_queries: int,
    device: torch.device,
    generator: torch.Generator,
) -> dict[str, torch.Tensor]:
    """Synthetic network inputs: the unified batch's tensors for ``forward``."""
    height, width = image_hw_px
    intrinsics, ego_SE3_cam = make_camera_ring(batch, cameras, image_hw_px)
    queries = torch.rand(batch, n_queries, 4, generator=generator)
    lower = torch.tensor([-40.0, -40.0, -1.0, 0.0])
    extent = torch.tensor([80.0, 80.0, 6.4, 0.0])
    inputs = {
        "images": torch.randn(batch, cameras, 3, height, width, generator=generator),
        "camera_mask": torch.ones(batch, cameras, dtype=torch.bool),
        "intrinsics": intrinsics,
        "ego_SE3_cam": ego_SE3_cam,
        "cam_time_s": torch.zeros(batch, cameras),
        "queries": lower + queries * extent,
    }
    return {key: value.to(device) for key, value in inputs.items()}


def bev_memory_sweep(config: NetworkConfig, batch: int) -> dict[str, Any]:
    """fp32 BEV tensor size for each supervised range, with and without contraction."""
    lcs = config.lcs
    contracted = BEVGridSpec(lcs.grid_size, True, lcs.k_hr_m, lcs.beta)
    cell_m = contracted.inner_cell_size_m
    bytes_per_cell = batch * config.hidden_dim * 4
    out: dict[str, Any] = {"cell_size_m": cell_m, "contraction": {}, "no_contraction": {}}
    for range_m in SWEEP_RANGES_M:
        key = f"{range_m:g}m"
        out["contraction"][key] = {
            "grid_size": lcs.grid_size,
            "bev_mb": bytes_per_cell * lcs.grid_size**2 / 2**20,
        }
        linear = BEVGridSpec(math.ceil(2.0 * range_m / cell_m - 1e-9), False, range_m=range_m)
        out["no_contraction"][key] = {
            "grid_size": linear.grid_size,
            "cell_size_m": linear.inner_cell_size_m,
            "bev_mb": bytes_per_cell * linear.grid_size**2 / 2**20,
        }
    return out


def _median_ms(samples: list[float]) -> float:
    return 1000.0 * statistics.median(samples)


def run(args: argparse.Namespace) -> dict[str, Any]:
    config_path = Path(args.config)
    config = load_network_config(config_path)
    result: dict[str, Any] = {"config_file": str(config_path), "config": asdict(config)}
    if args.range_sweep:
        result["range_sweep"] = bev_memory_sweep(config, args.batch)
        return result
    if args.device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda: no CUDA device is available")
    device = torch.device(args.device)
    torch.manual_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    with skip_pretrained_weights():  # timing needs the architecture, not the weights
        network = QueryOccNetwork(config).to(device)
    network.train(args.train_step)
    inputs = make_inputs(
        args.batch, args.cameras, tuple(args.image_size), args.queries, device, generator
    )
    rig = CameraRig(**{k: v for k, v in inputs.items() if k != "queries"})
    sync: Callable[[], None] = torch.cuda.synchronize if device.type == "cuda" else lambda: None
    autocast = (
        torch.autocast(device_type=device.type, dtype=torch.bfloat16)
        if args.bf16
        else nullcontext()
    )
    grad_mode = nullcontext() if args.train_step else torch.inference_mode()
    stages: dict[str, list[float]] = {
        k: [] for k in ("encoder", "lcs", "bev", "decode", "backward")
    }
    totals: list[float] = []
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    for iteration in range(args.warmup + args.repeats):
        network.zero_grad(set_to_none=True)
        sync()
        start = time.perf_counter()
        marks = [start]
        with grad_mode, autocast:
            features = network.encode_images(rig)
            sync()
            marks.append(time.perf_counter())
            lifted, depth_logits = network.lift(features, rig)
            sync()
            marks.append(time.perf_counter())
            bev = network.process_bev(lifted)
            sync()
            marks.append(time.perf_counter())
            scene = SceneEncoding(bev=bev, lifted_bev=lifted, depth_logits=depth_logits)
            out = network.decode(scene, inputs["queries"], chunk_size=args.chunk_size)
            sync()
            marks.append(time.perf_counter())
        if args.train_step:
            heads = (out.occ_logit, out.sem_logits, out.vfm)
            loss = sum(v.float().mean() for v in heads if v is not None)
            loss = loss + depth_logits.float().mean()
            loss.backward()
            sync()
        marks.append(time.perf_counter())
        if iteration >= args.warmup:
            for key, t0, t1 in zip(stages, marks[:-1], marks[1:], strict=True):
                stages[key].append(t1 - t0)
            totals.append(marks[-1] - start)
    timings = {f"{key}_ms": _median_ms(values) for key, values in stages.items()}
    if not args.train_step:
        del timings["backward_ms"]
    total_ms = _median_ms(totals)
    if device.type == "cuda":
        peak_mb, peak_kind = torch.cuda.max_memory_allocated(device) / 2**20, "cuda_max_allocated"
    else:
        # Linux reports ru_maxrss in KiB.
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        peak_kind = "process_max_rss"
    result.update(
        timings,
        total_ms=total_ms,
        fps=1000.0 * args.batch / total_ms,
        peak_mem_mb=peak_mb,
        peak_mem_kind=peak_kind,
        params_m=sum(p.numel() for p in network.parameters()) / 1e6,
        device=str(device) if device.type == "cpu" else torch.cuda.get_device_name(device),
        mode="train_step" if args.train_step else "inference",
        bf16=bool(args.bf16),
        batch=args.batch,
        cameras=args.cameras,
        image_size=list(args.image_size),
        queries=args.queries,
        repeats=args.repeats,
        warmup=args.warmup,
        torch_threads=torch.get_num_threads(),
    )
    return result
