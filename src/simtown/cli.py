"""``queryocc-sim``: write a simtown dataset in nuScenes format (plus Occ3D GT and pseudo-labels).

Example::

    queryocc-sim --out data/simtown --scenes 16 --frames 10 --seed 0 --val-scenes 4

Cameras are rendered at keyframes only (2 Hz); the lidar also at ``--sweeps`` non-key sweeps
between keyframes. A rerun with the same parameters skips finished scenes; the tables are
written after the last scene.

``--format av2`` / ``--format nuplan`` write the same scenes in the Argoverse 2 Sensor or the
nuPlan layout instead (``simtown.export_av2`` / ``export_nuplan``: their own camera rigs, lidar
only unless ``--pseudolabels``)::

    queryocc-sim --format av2 --out data/simtown-av2 --scenes 16 --frames 10 --seed 0 --val-scenes 4

``--format rig`` writes them as rig logs, the folder format for one's own recordings
(``simtown.export_rig``: the nuScenes rig and images, ``--distort`` for lens-distorted cameras)::

    queryocc-sim --format rig --out data/simtown-rig --scenes 4 --frames 10 --val-scenes 1

``--format rosbag2`` / ``rosbag1`` record those rig logs as ROS 2 bags (``--rosbag-storage
sqlite3|mcap``) or ROS 1 ``.bag`` files, one per scene (``simtown.export_rosbag``; needs the
``rosbag`` extra), for ``queryocc-import rosbag``.

The same from Python: :func:`simtown.generate.write_world` (:func:`simtown.export_rig.export_rig`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Final

from queryocc_pl.atomic_io import folder_write_problem
from queryocc_pl.console import add_common_arguments, configure_console_logging
from simtown.config import SimConfig
from simtown.export_rig import FORMAT as RIG_FORMAT
from simtown.export_rig import export_rig
from simtown.generate import FORMATS, write_world

#: ``--format`` values of simtown.export_rosbag (imported only for them: it needs ``rosbags``)
ROSBAG_FORMATS: Final[tuple[str, ...]] = ("rosbag2", "rosbag1")
ROSBAG_STORAGES: Final[tuple[str, ...]] = ("sqlite3", "mcap")
ROSBAG_HINT: Final[str] = "pip install 'queryocc-pl[rosbag]' (the rosbags package)"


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
        choices=(*FORMATS, RIG_FORMAT, *ROSBAG_FORMATS),
        default="nuscenes",
        help="dataset layout to write (default nuscenes; rig: rig logs, docs/datasets.md; "
        "rosbag2/rosbag1: those rig logs as ROS bags, one per scene)",
    )
    p.add_argument(
        "--distort",
        action="store_true",
        help="rig, rosbag2, rosbag1: lens-distorted cameras (front OpenCV radial-tangential, "
        "back fisheye)",
    )
    p.add_argument(
        "--rosbag-storage",
        choices=ROSBAG_STORAGES,
        default=ROSBAG_STORAGES[0],
        help="rosbag2: the storage plugin (default sqlite3)",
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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_console_logging(args, argv)
    problem = folder_write_problem(args.out)
    if problem is not None:
        print(f"queryocc-sim: --out {args.out}: {problem}", file=sys.stderr)
        return 2
    if args.format in (RIG_FORMAT, *ROSBAG_FORMATS):
        return _write_rig(args)
    try:
        report = write_world(
            config_from_args(args),
            args.out,
            args.format,
            workers=args.workers,
            sweeps_per_keyframe=args.sweeps_per_keyframe,
            pseudolabels=args.pseudolabels,
            timings=args.profile,
        )
    except ValueError as err:
        print(f"queryocc-sim: {err}", file=sys.stderr)
        return 2
    if args.profile and report.fmt == "nuscenes":
        profile = {
            "keyframes": report.keyframes,
            "wall_s": round(report.wall_s, 2),
            "per_keyframe_s": {k: round(v, 4) for k, v in report.per_keyframe_s.items()},
        }
        print(json.dumps(profile, indent=1))
    if report.fmt == "nuscenes":
        done = f"{report.scenes} scenes ({report.rendered} rendered)"
    else:
        done = f"{report.scenes} scenes as {report.fmt}"
    print(f"queryocc-sim: {done} in {report.root} ({report.wall_s:.1f} s)")
    return 0


def _write_rig(args: argparse.Namespace) -> int:
    """``--format rig`` (``rosbag2``, ``rosbag1``): the scenes as rig logs (ROS bags) in
    ``--out``."""
    start = time.perf_counter()
    try:
        config = config_from_args(args)
        if args.format == RIG_FORMAT:
            export_rig(config, args.out, distorted=args.distort)
        else:
            try:
                from simtown.export_rosbag import export_rosbag
            except ImportError as err:
                print(
                    f"queryocc-sim: --format {args.format}: {err}; {ROSBAG_HINT}", file=sys.stderr
                )
                return 2
            export_rosbag(
                config, args.out, args.format, distorted=args.distort, storage=args.rosbag_storage
            )
    except ValueError as err:
        print(f"queryocc-sim: {err}", file=sys.stderr)
        return 2
    lenses = "distorted" if args.distort else "pinhole"
    kind = "rig logs" if args.format == RIG_FORMAT else f"{args.format} bags"
    wall_s = time.perf_counter() - start
    print(f"queryocc-sim: {config.scenes} scenes as {lenses} {kind} in {args.out} ({wall_s:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
