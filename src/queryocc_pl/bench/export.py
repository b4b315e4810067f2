"""``queryocc-bench export``: latency and memory of an export in onnxruntime vs eager PyTorch.

The same work both ways: one rig of the export's input size (random images, a camera ring) ->
the BEV (the encoder graph / ``encode_scene``) -> the Occ3D grid's labels (the voxel graph /
``predict_voxels``: 640k voxel centres). Each backend runs in a fresh subprocess of its own, so
its peak resident memory (``ru_maxrss``) is its alone; ``rss_loaded_mb`` is the process after
loading the model and before the first run. Latencies are medians over ``--repeats`` runs after
one warm-up.

GPU: measured only where CUDA is present (torch's and onnxruntime's CUDA provider); otherwise the
section says it is absent and why, and gives no figure. TensorRT is not measured here: the
commands that would build and time an engine are listed, marked unmeasured.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Final

#: ``trtexec`` commands for the exported graphs, never run by this benchmark
TENSORRT_COMMANDS: Final[tuple[str, ...]] = (
    "trtexec --onnx=DIR/encoder.onnx --saveEngine=DIR/encoder.plan --fp16",
    "trtexec --onnx=DIR/voxels.onnx --saveEngine=DIR/voxels.plan --fp16",
    "trtexec --loadEngine=DIR/encoder.plan --iterations=50 --avgRuns=50",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="an export folder of queryocc-export")
    parser.add_argument("--ckpt", default=None, help="default: the sidecar's checkpoint")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs (default 5)")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads of both backends")


def _rss_mb() -> float:
    """Peak resident memory of this process so far, MiB (Linux: ru_maxrss is KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed(fn: Any, repeats: int) -> tuple[list[float], Any]:
    out = fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return times, out


def _ms(times: list[float]) -> float:
    return round(1000.0 * statistics.median(times), 1)


def worker(backend: str, model_dir: Path, ckpt: str | None, repeats: int, threads: int) -> dict:
    """One backend's figures (runs inside the benchmark's subprocess)."""
    from queryocc_pl.deploy.sidecar import DeploySidecar

    sidecar = DeploySidecar.read(model_dir)
    image_hw = (int(sidecar.image["height_px"]), int(sidecar.image["width_px"]))
    cameras = sidecar.num_cameras or len(sidecar.cameras)
    batch = sidecar.batch or 1
    if backend == "onnxruntime":
        from queryocc_pl.deploy.runtime import DeployedModel

        model = DeployedModel(model_dir, providers=["CPUExecutionProvider"], threads=threads)
        rig = _numpy_rig(batch, cameras, image_hw)
        loaded = _rss_mb()
        encode_times, bev = _timed(lambda: model.encode(rig), repeats)
        voxel_times, _ = _timed(lambda: model.voxels(bev), repeats)
        label = "onnxruntime " + __import__("onnxruntime").__version__ + " CPUExecutionProvider"
    else:
        import torch

        from queryocc_pl.deploy.export import example_rig
        from queryocc_pl.geometry.camera_rig import CameraRig
        from queryocc_pl.model.lightning_module import QueryOccModule
        from queryocc_pl.model.pretrained import skip_pretrained_weights

        torch.set_num_threads(threads)
        path = ckpt or sidecar.checkpoint.get("path")
        if not path or not Path(path).is_file():
            raise FileNotFoundError(f"--ckpt {path}: file not found (the PyTorch side needs it)")
        with skip_pretrained_weights():
            module = QueryOccModule.load_from_checkpoint(path, map_location="cpu").eval()
        images, intrinsics, poses, times = example_rig(batch, cameras, image_hw, torch.float32)
        mask = torch.ones((batch, cameras), dtype=torch.bool)
        rig = CameraRig(images, mask, intrinsics, poses, times)
        loaded = _rss_mb()
        with torch.no_grad():
            encode_times, scene = _timed(lambda: module.network.encode_scene(rig), repeats)
            voxel_times, _ = _timed(lambda: module.predict_voxels(scene), repeats)
        label = f"torch {torch.__version__} eager, CPU"
    return {
        "backend": label,
        "threads": threads,
        "encode_ms": _ms(encode_times),
        "voxels_ms": _ms(voxel_times),
        "total_ms": _ms([a + b for a, b in zip(encode_times, voxel_times, strict=True)]),
        "rss_loaded_mb": round(loaded, 1),
        "rss_peak_mb": round(_rss_mb(), 1),
        "repeats": repeats,
    }


def _numpy_rig(batch: int, cameras: int, image_hw: tuple[int, int]) -> dict[str, Any]:
    """The encoder feeds without torch (its import would count in the runtime's memory): random
    images and a camera ring as :func:`queryocc_pl.deploy.export.example_rig` (values do not
    change the work)."""
    import numpy as np

    height, width = image_hw
    rng = np.random.default_rng(0)
    k = np.array([[width / 2, 0, width / 2], [0, width / 2, height / 2], [0, 0, 1]], np.float32)
    pose = np.eye(4, dtype=np.float32)
    pose[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    shape = (batch, cameras)
    return {
        "images": rng.standard_normal((*shape, 3, height, width), dtype=np.float32),
        "intrinsics": np.broadcast_to(k, (*shape, 3, 3)).copy(),
        "ego_SE3_cam": np.broadcast_to(pose, (*shape, 4, 4)).copy(),
        "cam_time_s": np.zeros(shape, np.float32),
    }


def _gpu_section() -> dict[str, Any]:
    import onnxruntime as ort
    import torch

    providers = ort.get_available_providers()
    cuda = torch.cuda.is_available()
    if not cuda and "CUDAExecutionProvider" not in providers:
        return {
            "available": False,
            "reason": "no GPU on this machine: torch.cuda.is_available() is False and "
            f"onnxruntime's providers are {providers}; no figure is given",
        }
    return {
        "available": True,
        "measured": False,
        "reason": "a GPU is present; this benchmark times the CPU only (run make bench-gpu)",
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    model_dir = Path(args.model)
    from queryocc_pl.deploy.sidecar import DeploySidecar

    sidecar = DeploySidecar.read(model_dir)  # a clear error before the subprocesses start
    results = {}
    for backend in ("torch", "onnxruntime"):
        command = [
            sys.executable,
            "-m",
            "queryocc_pl.bench.export",
            backend,
            str(model_dir),
            args.ckpt or "",
            str(args.repeats),
            str(args.threads),
        ]
        env = {**os.environ, "WANDB_MODE": "offline", "HF_HUB_OFFLINE": "1"}
        done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
        if done.returncode != 0:
            tail = done.stderr.strip().splitlines()[-1:] or ["no output"]
            raise ValueError(f"export bench, {backend}: {tail[0]}")
        results[backend] = json.loads(done.stdout.strip().splitlines()[-1])
    speedup = results["torch"]["total_ms"] / max(results["onnxruntime"]["total_ms"], 1e-9)
    return {
        "model": str(model_dir),
        "dtype": sidecar.dtype,
        "image_hw": [sidecar.image["height_px"], sidecar.image["width_px"]],
        "cameras": sidecar.num_cameras or len(sidecar.cameras),
        "batch": sidecar.batch or 1,
        "cpu": {**results, "onnxruntime_speedup": round(speedup, 2), "cores": os.cpu_count()},
        "gpu": _gpu_section(),
        "tensorrt": {"measured": False, "commands": list(TENSORRT_COMMANDS)},
    }


if __name__ == "__main__":
    _backend, _model, _ckpt, _repeats, _threads = sys.argv[1:6]
    figures = worker(_backend, Path(_model), _ckpt or None, int(_repeats), int(_threads))
    print(json.dumps(figures))
