"""``queryocc-import``: recordings into the rig-log format (docs/datasets.md, "From a ROS bag").

    queryocc-import rosbag BAG --out ROOT --cameras TOPIC[=NAME] [TOPIC[=NAME] ...]
        [--camera-info TOPIC ...] [--odometry TOPIC] [--lidar TOPIC]
        [--base-frame base_link] [--world-frame odom] [--log-id ID] [--split train|val|test]
        [--raw-format png|jpg] [--no-progress]

``BAG`` is a ROS 1 ``.bag`` or a ROS 2 rosbag2 folder (sqlite3 or mcap storage), read with the
pure-Python ``rosbags`` package (``pip install 'queryocc-pl[rosbag]'``). The log is written to
``ROOT/logs/<ID>`` (``ID``: the bag's name), which ``RigLogDataModule(root=ROOT)`` reads. A
rerun skips the images and sweeps already written. A JSON summary goes to stdout.

Exit status: 0 on success, 2 with a one-line error on stderr (a topic not in the bag, a camera
without CameraInfo, a tf chain that does not connect, ``rosbags`` not installed, an ``--out``
that cannot be written).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Final

from queryocc_pl.atomic_io import folder_write_problem
from queryocc_pl.console import add_common_arguments, configure_console_logging
from queryocc_pl.data.rosbag_import import BagImport, camera_topics, import_rosbag
from queryocc_pl.errors import QueryOccInputError

PROG: Final[str] = "queryocc-import"
INPUT_ERROR_STATUS: Final[int] = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    add_common_arguments(parser)
    commands = parser.add_subparsers(dest="command", required=True)
    bag = commands.add_parser(
        "rosbag",
        help="a ROS 1 .bag or ROS 2 rosbag2 folder -> one rig log",
        description="A ROS 1 .bag or ROS 2 rosbag2 folder (sqlite3 or mcap) -> ROOT/logs/<ID>.",
    )
    bag.add_argument("bag", type=Path, help="a .bag file or a rosbag2 folder")
    bag.add_argument("--out", type=Path, required=True, help="the rig-log root (ROOT)")
    bag.add_argument("--log-id", help="the log's folder name under ROOT/logs (default: the bag's)")
    bag.add_argument(
        "--cameras",
        nargs="+",
        required=True,
        metavar="TOPIC[=NAME]",
        help="sensor_msgs/CompressedImage or Image topics, in rig.yaml order; NAME is the camera "
        "folder (default from the topic: /cam_front/image_raw/compressed -> cam_front)",
    )
    bag.add_argument(
        "--camera-info",
        nargs="+",
        metavar="TOPIC",
        help="sensor_msgs/CameraInfo topics, one per camera (default <camera namespace>/camera_info)",
    )
    bag.add_argument(
        "--odometry",
        metavar="TOPIC",
        help="nav_msgs/Odometry topic of the poses (default: /tf from --world-frame to the base)",
    )
    bag.add_argument("--lidar", metavar="TOPIC", help="sensor_msgs/PointCloud2 topic")
    bag.add_argument(
        "--base-frame",
        default="base_link",
        help="the vehicle frame (x forward, y left, z up) the extrinsics are relative to",
    )
    bag.add_argument(
        "--world-frame", default="odom", help="parent frame of the /tf poses (without --odometry)"
    )
    bag.add_argument(
        "--split", choices=("train", "val", "test"), help="add the log to ROOT/splits.json"
    )
    bag.add_argument(
        "--raw-format",
        choices=("png", "jpg"),
        default="png",
        help="file format of raw sensor_msgs/Image frames (compressed ones keep their bytes)",
    )
    bag.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Console script ``queryocc-import`` (module docstring); returns the exit status."""
    args = build_parser().parse_args(argv)
    configure_console_logging(args, argv)
    prog = f"{PROG} {args.command}"
    problem = folder_write_problem(args.out)
    if problem is not None:
        print(f"{prog}: error: --out {args.out}: {problem}", file=sys.stderr)
        return INPUT_ERROR_STATUS
    bag_path = args.bag.resolve()
    if bag_path.suffix in (".db3", ".mcap"):  # a rosbag2 storage file: the bag is its folder
        bag_path = bag_path.parent
    try:
        spec = BagImport(
            bag=args.bag,
            root=args.out,
            log_id=args.log_id or bag_path.name.removesuffix(".bag"),
            cameras=camera_topics(args.cameras, args.camera_info),
            odometry=args.odometry,
            lidar=args.lidar,
            base_frame=args.base_frame,
            world_frame=args.world_frame,
            raw_suffix=f".{args.raw_format}",
            split=args.split,
        )
        summary = import_rosbag(spec, progress=not args.no_progress)
    except QueryOccInputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr, flush=True)
        return INPUT_ERROR_STATUS
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
