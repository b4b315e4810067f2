"""``queryocc-bench data``: what one training sample costs, as the config's training dataset makes it.

Builds the ``data`` block of a training config (``configs/queryocc.yaml``, ``configs/demo.yaml``
...; ``--dataroot`` / ``--version`` point it elsewhere, e.g. at a ``queryocc-sim --image-size 1600
900`` world), sets up its training set and times ``dataset[i]`` — the very ``__getitem__`` the
loader workers run — on ``--samples`` items after one warm-up. The stages are the training code's
own functions, timed in place while the samples are drawn:

* ``pseudo_read``: opening the pseudo-label cache's entries (a shuffled entry: its header; a
  raster entry: the whole ``.npy`` / ``.png``, read and decoded; VFM ``.npy``),
* ``draw``: drawing each frame's pixels (``pixel_draw.draw_frame_pixels``: reading the windows
  of a shuffled entry, i.e. only the drawn pixels),
* ``images``: input images read, decoded, resized, cropped and normalised,
* ``lidar_read``: lidar sweeps read and moved to ego t0 (lidar supervision),
* ``lift``: the drawn pixels lifted to labelled points,
* ``lidar_label``: lidar points labelled by camera projection,
* ``subsample``: the per-frame subsampling, ``queries``: the 4D query draws (free-space rays
  included), ``depth_targets``: the depth-bin targets (pseudo: the input frame's whole depth
  maps read and min-pooled per cell),

plus ``other`` (the rest of ``__getitem__``: poses, the window, assembling the sample).
``mb_read_per_sample`` is the process's bytes read through ``read`` calls per sample
(``/proc/self/io`` ``rchar``: page-cache hits count, memory-mapped reads would not).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
import yaml

from queryocc_pl.data import keyframe_dataset
from queryocc_pl.data.base_datamodule import QueryOccDataModule
from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache
from queryocc_pl.supervision import builder, pseudo_points

#: stage -> (object, attribute) of the training code timed in place (none calls another)
STAGES: dict[str, tuple[Any, str]] = {
    "pseudo_read": (PseudoLabelCache, "open_depth"),
    "pseudo_read_semantics": (PseudoLabelCache, "open_semantics"),
    "pseudo_read_vfm": (PseudoLabelCache, "read_vfm"),
    "draw": (pseudo_points, "draw_frame_pixels"),
    "lift": (pseudo_points, "lift_frame_pixels"),
    "lidar_label": (builder, "lidar_cloud"),
    "subsample": (builder, "subsample"),
    "subsample_pseudo": (pseudo_points, "subsample"),
    "queries": (builder, "generate_queries"),
    "queries_free_space": (builder, "free_space_queries"),
    "depth_targets": (builder, "pseudo_depth_targets"),
    "depth_targets_lidar": (builder, "depth_targets"),
}
#: stages reported together (the reads of one cache, the two subsample calls, the two query draws)
MERGED: dict[str, str] = {
    "pseudo_read_semantics": "pseudo_read",
    "pseudo_read_vfm": "pseudo_read",
    "subsample_pseudo": "subsample",
    "queries_free_space": "queries",
    "depth_targets_lidar": "depth_targets",
}
#: dataset methods timed on the instance
DATASET_STAGES: dict[str, str] = {"images": "_input_camera", "lidar_read": "_add_lidar"}


class BenchDataError(ValueError):
    """The config cannot give a training dataset (named key or file)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="a training config (its data block)")
    parser.add_argument("--dataroot", help="replace the config's dataroot (and paths below it)")
    parser.add_argument("--version", help="replace the config's nuScenes version")
    parser.add_argument("--samples", type=int, default=8, help="timed samples (after 1 warm-up)")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")


def data_block(config: Path, dataroot: str | None, version: str | None) -> dict[str, Any]:
    """The ``data`` block of ``config``, with ``dataroot`` / ``version`` replaced (the config's
    cache and Occ3D folders below its old dataroot move with it) and no world generation."""
    if not config.is_file():
        raise BenchDataError(f"--config {config}: no such file")
    raw = yaml.safe_load(config.read_text()) or {}
    data = raw.get("data")
    if isinstance(data, str):  # `data: data/x.yaml`, relative to the config
        data = yaml.safe_load((config.parent / data).read_text())
    if not isinstance(data, dict) or "class_path" not in data:
        raise BenchDataError(f"{config}: key 'data' must be a class_path/init_args block")
    init = data.setdefault("init_args", {})
    if "prepare_simtown" in init:
        init["prepare_simtown"] = None  # time reading a world, never writing one
    if dataroot is not None:
        old = init.get("dataroot")
        if old is None:
            raise BenchDataError(f"{config}: data.init_args has no 'dataroot' to replace")
        for key in ("pseudolabel_root", "occ3d_root"):
            value = init.get(key)
            if isinstance(value, str) and value.startswith(str(old)):
                init[key] = str(dataroot) + value[len(str(old)) :]
        init["dataroot"] = str(dataroot)
    if version is not None:
        init["version"] = version
    return data


def build_train_set(data: dict[str, Any]) -> Any:
    """The training dataset of a ``data`` block, as ``queryocc-cli fit`` sets it up (its
    validation set is not built)."""
    from jsonargparse import ArgumentParser

    parser = ArgumentParser(exit_on_error=False)
    parser.add_subclass_arguments(QueryOccDataModule, "data", required=True)
    datamodule = parser.instantiate_classes(parser.parse_object({"data": data})).data
    datamodule.prepare_data()
    train_set = datamodule.build_dataset("train")  # what setup("fit") builds, without val
    if not isinstance(train_set, keyframe_dataset.KeyframeDataset):
        raise BenchDataError(
            f"data: {type(datamodule).__name__} has no keyframe training set to time "
            "(a mixture: bench one of its datasets' configs)"
        )
    return train_set


def _read_chars() -> int | None:
    """Bytes this process has read through read calls (``/proc/self/io`` rchar), if known."""
    try:
        for line in Path("/proc/self/io").read_text().splitlines():
            if line.startswith("rchar:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@contextlib.contextmanager
def timed_stages(dataset: Any, totals: dict[str, float]) -> Iterator[None]:
    """Accumulate the seconds spent in every stage into ``totals`` while inside."""

    def wrap(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[name] = totals.get(name, 0.0) + time.perf_counter() - start

        return timed

    saved = []
    try:
        for name, (owner, attribute) in STAGES.items():
            saved.append((owner, attribute, owner.__dict__[attribute]))
            setattr(owner, attribute, wrap(name, getattr(owner, attribute)))
        for name, method in DATASET_STAGES.items():
            setattr(dataset, method, wrap(name, getattr(dataset, method)))
        yield
    finally:
        for owner, attribute, original in saved:
            setattr(owner, attribute, original)
        for method in DATASET_STAGES.values():
            dataset.__dict__.pop(method, None)


def run(args: argparse.Namespace) -> dict[str, Any]:
    torch.set_num_threads(args.threads)
    if args.samples < 1:
        raise BenchDataError(f"--samples must be >= 1, got {args.samples}")
    dataset = build_train_set(data_block(Path(args.config), args.dataroot, args.version))
    n = min(args.samples + 1, len(dataset))
    if n < 2:
        raise BenchDataError(f"the training set has {len(dataset)} item(s); need 2 or more")
    seconds, read_mb, per_stage = [], [], []
    queries = 0
    totals: dict[str, float] = {}
    with timed_stages(dataset, totals):
        for position in range(n):
            totals.clear()
            before = _read_chars()
            start = time.perf_counter()
            sample = dataset[(position, 0)]
            elapsed = time.perf_counter() - start
            after = _read_chars()
            if position == 0:
                continue  # warm-up: imports, first allocations
            seconds.append(elapsed)
            if before is not None and after is not None:
                read_mb.append((after - before) / 1e6)
            merged: dict[str, float] = {}
            for name, value in totals.items():
                merged[MERGED.get(name, name)] = merged.get(MERGED.get(name, name), 0.0) + value
            merged["other"] = max(0.0, elapsed - sum(merged.values()))
            per_stage.append(merged)
            queries = int(sample.queries.shape[0])
    names = sorted({name for stages in per_stage for name in stages})
    s_per_sample = statistics.median(seconds)
    return {
        "config": str(args.config),
        "dataset": dataset.dataset_name,
        "samples": len(seconds),
        "threads": torch.get_num_threads(),
        "s_per_sample": s_per_sample,
        "s_min": min(seconds),
        "stages_s": {
            name: statistics.median(stages.get(name, 0.0) for stages in per_stage) for name in names
        },
        "mb_read_per_sample": statistics.median(read_mb) if read_mb else None,
        "samples_per_s_per_core": 1.0 / (s_per_sample * torch.get_num_threads()),
        "queries": queries,
        "cameras": int(sample.images.shape[0]),
        "frames": len(dataset.config.supervision.offsets),
    }
