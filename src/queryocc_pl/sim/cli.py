"""``queryocc-sim``: write a simtown dataset in nuScenes format (plus Occ3D GT and pseudo-labels).

Example::

    queryocc-sim --out data/simtown --scenes 16 --frames 10 --seed 0 --val-scenes 4

Cameras are rendered at keyframes only (2 Hz); the lidar also at ``--sweeps`` non-key sweeps
between keyframes. A rerun with the same parameters skips finished scenes; the tables are
written after the last scene.

``--format av2`` / ``--format nuplan`` write the same scenes in the Argoverse 2 Sensor or the
nuPlan layout instead (``queryocc_pl.sim.export_av2`` / ``export_nuplan``: their own camera rigs,
lidar only unless ``--pseudolabels``)::

    queryocc-sim --format av2 --out data/simtown-av2 --scenes 16 --frames 10 --seed 0 --val-scenes 4
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tqdm import tqdm

from queryocc_pl.atomic_io import folder_write_problem
from queryocc_pl.console import add_common_arguments, configure_console_logging
from queryocc_pl.sim.pipeline import SimConfig, finalize, generate_scene, load_fragment


def build_parser() -> argparse.ArgumentParser:
    d = SimConfig()
    p = argparse.ArgumentParser(prog="queryocc-sim", description=__doc__.split("\n")[0])
    add_common_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="dataset root (nuScenes dataroot)")
    p.add_argument("--scenes", type=int, default=d.scenes)
    p.add_argument("--frames", type=int, default=d.frames, help="keyframes per scene (2 Hz)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument(
        "--image-size",
        type=int,
        nargs=2,
        metavar=("W", "H"),
        default=(d.image_width, d.image_height),
    )
    p.add_argument(
        "--sweeps", type=int, default=d.sweeps, help="non-key lidar sweeps between keyframes"
    )
    p.add_argument("--val-scenes", type=int, default=d.val_scenes, help="the last M scenes are val")
    p.add_argument(
        "--depth-noise", type=float, default=d.depth_noise, help="std of inverse-depth noise, 1/m"
    )
    p.add_argument(
        "--label-flip", type=float, default=d.label_flip, help="fraction of pseudo-labels flipped"
    )
    p.add_argument(
        "--label-scale", type=float, default=d.label_scale, help="pseudo-label size / image size"
    )
    p.add_argument("--lidar-azimuth-steps", type=int, default=d.lidar_azimuth_steps)
    p.add_argument(
        "--sky-depth-m",
        type=float,
        default=d.sky_depth_m,
        help="pseudo depth written for sky pixels (a far limit, as a metric-depth model gives; 0 = none)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="scenes rendered in parallel",
    )
    p.add_argument("--profile", action="store_true", help="print time per stage and per keyframe")
    p.add_argument(
        "--format",
        choices=("nuscenes", "av2", "nuplan"),
        default="nuscenes",
        help="dataset layout to write (default nuscenes)",
    )
    p.add_argument(
        "--sweeps-per-keyframe",
        type=int,
        default=None,
        help="av2/nuplan: lidar sweeps per 0.5 s (default the real 10 Hz / 20 Hz: 5 / 10)",
    )
    p.add_argument(
        "--pseudolabels",
        action="store_true",
        help="av2/nuplan: also write the rendered depth and semantics as a pseudo-label cache",
    )
    return p


def config_from_args(args: argparse.Namespace) -> SimConfig:
    return SimConfig(
        scenes=args.scenes,
        frames=args.frames,
        seed=args.seed,
        image_width=args.image_size[0],
        image_height=args.image_size[1],
        sweeps=args.sweeps,
        val_scenes=args.val_scenes,
        depth_noise=args.depth_noise,
        label_flip=args.label_flip,
        label_scale=args.label_scale,
        lidar_azimuth_steps=args.lidar_azimuth_steps,
        sky_depth_m=args.sky_depth_m,
    )


def _worker(job: tuple[SimConfig, Path, int]) -> tuple[int, dict]:
    config, root, index = job
    return index, generate_scene(config, root, index)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_console_logging(args, argv)
    try:
        config = config_from_args(args)
    except ValueError as err:
        print(f"queryocc-sim: {err}", file=sys.stderr)
        return 2
    root: Path = args.out
    problem = folder_write_problem(root)
    if problem is not None:
        print(f"queryocc-sim: --out {root}: {problem}", file=sys.stderr)
        return 2
    root.mkdir(parents=True, exist_ok=True)
    if args.format != "nuscenes":
        return _export(args, config, root)
    fragments: dict[int, dict] = {}
    for i in range(config.scenes):
        frag = load_fragment(root, i, config)
        if frag is not None:
            fragments[i] = frag
    todo = [i for i in range(config.scenes) if i not in fragments]
    timings: dict[str, float] | None = {} if args.profile else None
    start = time.perf_counter()
    with tqdm(
        total=len(todo) * config.frames, unit="keyframe", desc="simtown", disable=None
    ) as bar:
        if args.workers <= 1 or len(todo) <= 1:
            for i in todo:
                fragments[i] = generate_scene(config, root, i, progress=bar.update, timings=timings)
        else:
            with ProcessPoolExecutor(max_workers=args.workers) as pool:
                for i, frag in pool.map(_worker, [(config, root, i) for i in todo]):
                    fragments[i] = frag
                    bar.update(config.frames)
    finalize(root, config, [fragments[i] for i in range(config.scenes)])
    elapsed = time.perf_counter() - start
    if timings is not None:
        n = max(1, len(todo) * config.frames)
        report = {
            "keyframes": len(todo) * config.frames,
            "wall_s": round(elapsed, 2),
            "per_keyframe_s": {k: round(v / n, 4) for k, v in sorted(timings.items())},
        }
        print(json.dumps(report, indent=1))
    print(
        f"queryocc-sim: {config.scenes} scenes ({len(todo)} rendered) in {root} ({elapsed:.1f} s)"
    )
    return 0


def _export(args: argparse.Namespace, config: SimConfig, root: Path) -> int:
    """``--format av2|nuplan``: render the scenes with that dataset's rig and layout."""
    from queryocc_pl.sim import export_av2, export_nuplan

    module = export_av2 if args.format == "av2" else export_nuplan
    export = export_av2.export_av2 if args.format == "av2" else export_nuplan.export_nuplan
    sweeps = args.sweeps_per_keyframe or module.DEFAULT_SWEEPS_PER_KEYFRAME
    start = time.perf_counter()
    try:
        with tqdm(
            total=config.scenes, unit="scene", desc=f"simtown-{args.format}", disable=None
        ) as bar:
            export(
                config,
                root,
                sweeps_per_keyframe=sweeps,
                pseudolabels=args.pseudolabels,
                progress=bar.update,
            )
    except ValueError as err:
        print(f"queryocc-sim: {err}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - start
    print(f"queryocc-sim: {config.scenes} scenes as {args.format} in {root} ({elapsed:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
