"""``queryocc-bench gpu`` (``make bench-gpu``): the accelerator figures in one JSON.

The figures it measures are described in ``docs/experiments.md``, "Measured figures".

One unattended run (well inside 10 minutes on one GPU) of the benchmarks that already exist, at
the paper's settings, each section its own sub-object:

* ``forward``: ``bench model`` of the paper network (``configs/model/queryocc.yaml``, ConvNeXt-B,
  6 x 224 x 704 images, 640k queries, bf16): per-stage latency and FPS,
* ``train_step``: the same network's forward + backward (``--train-step``) and its peak memory,
* ``rayiou``: ``bench rayiou`` on the device, ms per sample,
* ``data``: ``bench data`` of ``configs/queryocc.yaml`` on ``--world`` (a ``queryocc-sim
  --image-size 1600 900`` world; ``make bench-gpu`` generates it), one CPU core.

A section that fails reports its error instead of its figures, so one run always prints one JSON.
Without CUDA it refuses (exit 2) unless ``--device cpu`` is given (the test suite's small run).
"""

from __future__ import annotations

import argparse
import traceback
from collections.abc import Callable
from typing import Any

import torch

from queryocc_pl.bench import data as bench_data
from queryocc_pl.bench import model as bench_model
from queryocc_pl.bench import rayiou as bench_rayiou

PAPER_MODEL = "configs/model/queryocc.yaml"
PAPER_DATA = "configs/queryocc.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    parser.add_argument("--model-config", default=PAPER_MODEL, help="the network to time")
    parser.add_argument("--queries", type=int, default=640_000, help="queries per sample")
    parser.add_argument("--image-size", type=int, nargs=2, default=[224, 704], metavar=("H", "W"))
    parser.add_argument("--repeats", type=int, default=10, help="timed runs per model section")
    parser.add_argument("--no-bf16", action="store_true", help="float32 instead of bf16 autocast")
    parser.add_argument("--rayiou-samples", type=int, default=10)
    parser.add_argument("--data-config", default=PAPER_DATA, help="the config `bench data` reads")
    parser.add_argument("--world", help="dataroot for `bench data` (skipped without one)")
    parser.add_argument("--data-samples", type=int, default=6)


def _section(run: Callable[[argparse.Namespace], dict[str, Any]], **kwargs: Any) -> dict[str, Any]:
    """One benchmark's result, or its error (the other sections still run)."""
    try:
        return run(argparse.Namespace(**kwargs))
    except Exception as err:  # a section's failure is a figure of this report
        return {
            "error": f"{type(err).__name__}: {err}",
            "traceback": traceback.format_exc()[-2000:],
        }


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("no CUDA device: run it on a GPU machine (or --device cpu for a check)")
    model = {
        "config": args.model_config,
        "device": args.device,
        "queries": args.queries,
        "batch": 1,
        "image_size": list(args.image_size),
        "cameras": 6,
        "repeats": args.repeats,
        "warmup": 2,
        "bf16": not args.no_bf16,
        "chunk_size": None,
        "range_sweep": False,
        "seed": 0,
    }
    report: dict[str, Any] = {
        "device": torch.cuda.get_device_name(0) if args.device == "cuda" else "cpu",
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "forward": _section(bench_model.run, **model, train_step=False),
        "train_step": _section(bench_model.run, **model, train_step=True),
        "rayiou": _section(
            bench_rayiou.run,
            device=args.device,
            samples=args.rayiou_samples,
            origins=8,
            threads=0,
            seed=0,
        ),
    }
    if args.world:
        report["data"] = _section(
            bench_data.run, config=args.data_config, dataroot=args.world,
            version="v1.0-simtown", samples=args.data_samples, threads=1,
        )  # fmt: skip
    else:
        report["data"] = {"skipped": "no --world given"}
    return report
