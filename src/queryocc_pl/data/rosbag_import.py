"""A ROS bag (ROS 1 ``.bag``, or a ROS 2 rosbag2 folder in sqlite3 or mcap storage) written as
one rig log (docs/datasets.md, "Rig logs" and "From a ROS bag"), read with the pure-Python
``rosbags`` package (no ROS installation)::

    ROOT/logs/<log_id>/rig.yaml       cameras from CameraInfo, extrinsics from the tf tree
    ROOT/logs/<log_id>/poses.csv      world_SE3_ego from nav_msgs/Odometry (or /tf world -> base)
    ROOT/logs/<log_id>/cameras/<name>/<header.stamp ns>.jpg|.png
    ROOT/logs/<log_id>/lidar/<header.stamp ns>.npy

Two passes over the bag: the small topics first (``/tf_static``, ``/tf``, ``CameraInfo``,
odometry), so that a missing topic, a camera without calibration or a tf chain that does not
connect is refused before any image is written; then the images and sweeps, with a progress
bar. Resumable: every file is written atomically, a rerun skips the images and sweeps that exist
(counted in the summary), and ``rig.yaml`` / ``poses.csv`` are rewritten at the end, then read
back with the rig-log loader's own validation.

The message conversions are :mod:`queryocc_pl.data.rosbag_messages`.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import yaml
from PIL import Image
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from queryocc_pl.atomic_io import atomic_write_bytes
from queryocc_pl.data.rig_log_files import (
    IMAGE_SUFFIXES,
    LIDAR_SUFFIX,
    POSES_HEADER,
    SPLITS,
    read_poses_csv,
    read_rig_yaml,
)
from queryocc_pl.data.rosbag_messages import (
    FrameTree,
    RosbagMessageError,
    camera_lens,
    image_file,
    point_cloud,
    se3_from_ros,
    stamp_ns,
)
from queryocc_pl.errors import InputFileError, InputFileMissingError, QueryOccInputError
from queryocc_pl.geometry.undistortion import CameraLens

TF_STATIC: Final[str] = "/tf_static"
TF: Final[str] = "/tf"
IMAGE_TYPES: Final[tuple[str, ...]] = ("sensor_msgs/CompressedImage", "sensor_msgs/Image")
INFO_TYPE: Final[str] = "sensor_msgs/CameraInfo"
ODOMETRY_TYPE: Final[str] = "nav_msgs/Odometry"
LIDAR_TYPE: Final[str] = "sensor_msgs/PointCloud2"
TF_TYPE: Final[str] = "tf2_msgs/TFMessage"
#: topic name endings that are the image stream, not the camera (dropped from default names)
_IMAGE_ENDINGS: Final[tuple[str, ...]] = (
    "/compressed", "/image_raw", "/image_rect", "/image_color", "/image_rect_color", "/image",
)  # fmt: skip
INSTALL_HINT: Final[str] = (
    "queryocc-import rosbag needs the rosbags package (pure Python, no ROS installation): "
    "pip install 'queryocc-pl[rosbag]' (or pip install 'rosbags>=0.11,<0.12')"
)


class RosbagError(InputFileError):
    """A bag that cannot be imported as asked: not a bag, a topic missing or of another type, a
    camera without calibration, no poses (the message names the bag and topics)."""


class MissingPackageError(QueryOccInputError):
    """``rosbags`` is not installed (the message says how to install it)."""


@dataclass(frozen=True)
class CameraTopic:
    """One camera to import: its image topic, its folder name and its ``CameraInfo`` topic."""

    topic: str
    name: str
    info_topic: str


@dataclass(frozen=True)
class BagImport:
    """What to import from which bag, and where.

    Attributes:
        bag: a ``.bag`` file, a rosbag2 folder (or a ``.db3`` / ``.mcap`` file in one).
        root: the rig-log root; the log is ``root/logs/<log_id>``.
        log_id: the log's folder name.
        cameras: the cameras, in ``rig.yaml`` order.
        odometry: a ``nav_msgs/Odometry`` topic for the poses; None: ``/tf`` from
            ``world_frame`` to the base.
        lidar: a ``sensor_msgs/PointCloud2`` topic, or None.
        base_frame: the ego (vehicle) frame: x forward, y left, z up.
        world_frame: the parent frame of the ``/tf`` poses (unused with ``odometry``).
        raw_suffix: ``.png`` or ``.jpg``: how raw ``sensor_msgs/Image`` frames are encoded.
        split: add the log to ``root/splits.json`` under this split, or None.
    """

    bag: Path
    root: Path
    log_id: str
    cameras: tuple[CameraTopic, ...]
    odometry: str | None = None
    lidar: str | None = None
    base_frame: str = "base_link"
    world_frame: str = "odom"
    raw_suffix: str = ".png"
    split: str | None = None


def default_camera_name(topic: str) -> str:
    """A camera folder name from an image topic: ``/cam_front/image_raw/compressed`` ->
    ``cam_front``."""
    name = topic
    for _ in range(2):
        for ending in _IMAGE_ENDINGS:
            if name.endswith(ending) and len(name) > len(ending):
                name = name[: -len(ending)]
                break
    return name.strip("/").replace("/", "_") or "camera"


def default_info_topic(topic: str) -> str:
    """The ``CameraInfo`` beside an image topic, as ROS camera drivers publish it:
    ``/cam/image_raw/compressed`` -> ``/cam/camera_info``."""
    base = topic.removesuffix("/compressed")
    return base.rsplit("/", 1)[0] + "/camera_info" if "/" in base.strip("/") else "/camera_info"


def camera_topics(specs: list[str], info_topics: list[str] | None) -> tuple[CameraTopic, ...]:
    """``TOPIC[=NAME]`` arguments (and optional ``CameraInfo`` topics, one per camera, in order)
    as :class:`CameraTopic` s.

    Raises:
        RosbagError: a repeated name, or a number of info topics other than the cameras'.
    """
    if info_topics is not None and len(info_topics) != len(specs):
        raise RosbagError(
            f"--camera-info gives {len(info_topics)} topic(s) for {len(specs)} camera(s); give one "
            "per --cameras topic, in the same order (or none: <camera namespace>/camera_info)"
        )
    cameras = []
    for i, spec in enumerate(specs):
        topic, _, name = spec.partition("=")
        name = name or default_camera_name(topic)
        info = info_topics[i] if info_topics is not None else default_info_topic(topic)
        cameras.append(CameraTopic(topic, name, info))
    names = [c.name for c in cameras]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise RosbagError(f"--cameras: camera name(s) {repeated} repeated; name them TOPIC=NAME")
    return tuple(cameras)


def _plain_type(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs/Image`` (ROS 1 and ROS 2 spellings alike)."""
    return msgtype.replace("/msg/", "/")


def _open(bag: Path) -> Any:
    """An ``AnyReader`` of ``bag`` (not opened yet)."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:
        raise MissingPackageError(INSTALL_HINT) from err
    if not bag.exists():
        raise InputFileMissingError(f"bag not found: {bag}")
    if bag.is_file() and bag.suffix in (".db3", ".mcap"):
        bag = bag.parent  # a rosbag2 storage file: the bag is its folder
    try:
        # a rosbag2 bag without message definitions is read with ROS 2 Humble's types
        return AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    except Exception as err:  # rosbags' reader errors share no base class
        raise RosbagError(f"{bag}: not a ROS 1 .bag or a rosbag2 folder: {err}") from err


class _Bag:
    """An open bag: its topics and types, and their messages deserialised."""

    def __init__(self, reader: Any, path: Path) -> None:
        self.reader = reader
        self.path = path
        self.types = {
            name: _plain_type(info.msgtype or "?") for name, info in reader.topics.items()
        }
        self.counts = {name: info.msgcount for name, info in reader.topics.items()}

    def listing(self) -> str:
        """``topic (type), ...`` of the whole bag, for errors."""
        return ", ".join(f"{t} ({self.types[t]})" for t in sorted(self.types)) or "none"

    def require(self, topic: str, types: tuple[str, ...], what: str) -> None:
        """``topic`` is in the bag with one of ``types``.

        Raises:
            RosbagError: naming the bag's topics (missing) or the type found (another type).
        """
        if topic not in self.types:
            raise RosbagError(
                f"topic {topic!r} ({what}) is not in {self.path}; its topics: {self.listing()}"
            )
        if self.types[topic] not in types:
            raise RosbagError(
                f"topic {topic!r} ({what}) in {self.path} is {self.types[topic]}, expected "
                f"{' or '.join(types)}"
            )

    def messages(self, topics: list[str]) -> Iterator[tuple[str, Any]]:
        """``(topic, message)`` of ``topics``, in log-time order."""
        connections = [c for c in self.reader.connections if c.topic in topics]
        if not connections:
            return
        for connection, _, raw in self.reader.messages(connections=connections):
            try:
                msg = self.reader.deserialize(raw, connection.msgtype)
            except Exception as err:  # a corrupt or mistyped message
                raise RosbagError(
                    f"{self.path}: a message of {connection.topic!r} cannot be read as "
                    f"{connection.msgtype}: {err}"
                ) from err
            yield connection.topic, msg

    def first(self, topic: str) -> Any:
        """The first message of ``topic``."""
        for _, msg in self.messages([topic]):
            return msg
        raise RosbagError(f"topic {topic!r} of {self.path} has no message")


@dataclass(frozen=True)
class _Calibration:
    """What the small topics give: lens and extrinsics per camera, lidar extrinsics, poses."""

    lenses: dict[str, CameraLens]
    ego_SE3_cam: dict[str, np.ndarray]
    ego_SE3_lidar: np.ndarray | None
    poses: dict[int, np.ndarray]


def _check_topics(bag: _Bag, spec: BagImport) -> None:
    for cam in spec.cameras:
        bag.require(cam.topic, IMAGE_TYPES, f"camera {cam.name!r}")
        if cam.info_topic not in bag.types:
            infos = sorted(t for t, kind in bag.types.items() if kind == INFO_TYPE)
            raise RosbagError(
                f"no CameraInfo for camera {cam.name!r} ({cam.topic}): topic {cam.info_topic!r} "
                f"is not in {spec.bag}; give --camera-info TOPIC per camera (CameraInfo topics "
                f"there: {infos or 'none'})"
            )
        bag.require(cam.info_topic, (INFO_TYPE,), f"CameraInfo of camera {cam.name!r}")
    if spec.odometry is not None:
        bag.require(spec.odometry, (ODOMETRY_TYPE,), "--odometry")
    elif TF not in bag.types:
        raise RosbagError(
            f"{spec.bag} has no /tf for the poses (world frame {spec.world_frame!r} -> "
            f"{spec.base_frame!r}); give --odometry TOPIC; its topics: {bag.listing()}"
        )
    if spec.lidar is not None:
        bag.require(spec.lidar, (LIDAR_TYPE,), "--lidar")
    for topic in (TF_STATIC, TF):
        if topic in bag.types:
            bag.require(topic, (TF_TYPE,), "the tf tree")


def _calibration(bag: _Bag, spec: BagImport) -> _Calibration:
    """Pass 1: the tf tree, the ``CameraInfo`` s and the poses (module docstring)."""
    tree = FrameTree()
    info_of = {cam.info_topic: cam.name for cam in spec.cameras}
    infos: dict[str, Any] = {}
    world_poses: list[tuple[int, str, np.ndarray]] = []  # (t, child frame, world_SE3_child)
    small = [t for t in (TF_STATIC, TF) if t in bag.types] + list(info_of)
    small += [spec.odometry] if spec.odometry is not None else []
    for topic, msg in bag.messages(small):
        if topic in info_of:
            infos.setdefault(info_of[topic], msg)
        elif topic == spec.odometry:
            where = f"{spec.bag}: {topic} at {stamp_ns(msg.header)} ns"
            pose = se3_from_ros(msg.pose.pose.position, msg.pose.pose.orientation, where)
            world_poses.append((stamp_ns(msg.header), str(msg.child_frame_id), pose))
        else:
            for transform in msg.transforms:
                parent, child = str(transform.header.frame_id), str(transform.child_frame_id)
                where = f"{spec.bag}: {topic} {parent} -> {child}"
                parent_SE3_child = se3_from_ros(
                    transform.transform.translation, transform.transform.rotation, where
                )
                if topic == TF and spec.odometry is None and parent == spec.world_frame:
                    world_poses.append((stamp_ns(transform.header), child, parent_SE3_child))
                elif topic == TF_STATIC or spec.world_frame not in (parent, child):
                    tree.add(parent, child, parent_SE3_child)
    lenses, ego_SE3_cam = {}, {}
    for cam in spec.cameras:
        lenses[cam.name] = camera_lens(infos[cam.name], f"{spec.bag}: {cam.info_topic}")
        frame = str(bag.first(cam.topic).header.frame_id)
        ego_SE3_cam[cam.name] = tree.chain(
            spec.base_frame, frame, f"camera {cam.name!r}'s header.frame_id"
        )
    ego_SE3_lidar = None
    if spec.lidar is not None:
        frame = str(bag.first(spec.lidar).header.frame_id)
        ego_SE3_lidar = tree.chain(spec.base_frame, frame, f"{spec.lidar}'s header.frame_id")
    return _Calibration(lenses, ego_SE3_cam, ego_SE3_lidar, _base_poses(world_poses, tree, spec))


def _base_poses(
    world_poses: list[tuple[int, str, np.ndarray]], tree: FrameTree, spec: BagImport
) -> dict[int, np.ndarray]:
    """``{t_ns: world_SE3_base}`` from poses of the base or of a frame fixed to it."""
    if not world_poses:
        source = spec.odometry or f"/tf transforms from {spec.world_frame!r}"
        raise RosbagError(f"{spec.bag}: no poses in {source} (--world-frame names the parent)")
    child_SE3_base: dict[str, np.ndarray] = {}
    poses = {}
    for t_ns, child, world_SE3_child in world_poses:
        if child not in child_SE3_base:
            child_SE3_base[child] = (
                np.eye(4)
                if child == spec.base_frame
                else tree.chain(child, spec.base_frame, "the pose's child frame")
            )
        poses[t_ns] = world_SE3_child @ child_SE3_base[child]
    return poses


def _existing(folder: Path, t_ns: int, suffixes: tuple[str, ...]) -> bool:
    return any((folder / f"{t_ns}{s}").is_file() for s in suffixes)


def _check_size(data: bytes, lens: CameraLens, where: str) -> None:
    try:
        with Image.open(io.BytesIO(data)) as image:
            size = image.size
    except OSError as err:
        raise RosbagError(f"{where}: not a readable image ({err})") from err
    if size != (lens.width_px, lens.height_px):
        raise RosbagError(
            f"{where}: image is {size[0]}x{size[1]} but its CameraInfo gives "
            f"{lens.width_px}x{lens.height_px}"
        )


def _write_sensors(
    bag: _Bag, spec: BagImport, lenses: dict[str, CameraLens], log: Path, progress: bool
) -> dict[str, int]:
    """Pass 2: every image and sweep not written yet (the first image of each camera checked
    against its ``CameraInfo`` size); returns the counts."""
    folder_of = {cam.topic: (cam, log / "cameras" / cam.name) for cam in spec.cameras}
    counts = dict.fromkeys(("images_written", "images_skipped"), 0)
    counts |= dict.fromkeys(("sweeps_written", "sweeps_skipped"), 0)
    topics = [*folder_of, *([spec.lidar] if spec.lidar else [])]
    sized: set[str] = set()
    total = sum(bag.counts[t] for t in topics)
    with tqdm(total=total, unit="msg", desc="queryocc-import", disable=not progress) as bar:
        for topic, msg in bag.messages(topics):
            bar.update(1)
            t_ns = stamp_ns(msg.header)
            where = f"{spec.bag}: {topic} at {t_ns} ns"
            if topic == spec.lidar:
                if _existing(log / "lidar", t_ns, (LIDAR_SUFFIX,)):
                    counts["sweeps_skipped"] += 1
                    continue
                buffer = io.BytesIO()
                np.save(buffer, point_cloud(msg, where))
                atomic_write_bytes(log / "lidar" / f"{t_ns}{LIDAR_SUFFIX}", buffer.getvalue())
                counts["sweeps_written"] += 1
                continue
            cam, folder = folder_of[topic]
            if _existing(folder, t_ns, IMAGE_SUFFIXES):
                counts["images_skipped"] += 1
                continue
            data, suffix = image_file(msg, spec.raw_suffix, where)
            if cam.name not in sized:
                _check_size(data, lenses[cam.name], where)
                sized.add(cam.name)
            atomic_write_bytes(folder / f"{t_ns}{suffix}", data)
            counts["images_written"] += 1
    return counts


def _transform_yaml(dst_SE3_src: np.ndarray) -> dict[str, list[float]]:
    x, y, z, w = Rotation.from_matrix(dst_SE3_src[:3, :3]).as_quat()
    sign = -1.0 if w < 0 else 1.0  # w >= 0, as the other writers of the format
    return {
        "translation_m": [float(v) for v in dst_SE3_src[:3, 3]],
        "rotation_wxyz": [float(sign * v) for v in (w, x, y, z)],
    }


def rig_yaml_text(spec: BagImport, calibration: _Calibration) -> str:
    """``rig.yaml`` of the imported cameras (in ``spec.cameras`` order) and lidar."""
    cameras = []
    for cam in spec.cameras:
        lens = calibration.lenses[cam.name]
        k = lens.intrinsics
        cameras.append(
            {
                "name": cam.name,
                "model": lens.model,
                "width_px": lens.width_px,
                "height_px": lens.height_px,
                "intrinsics": [float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])],
                "distortion": [float(v) for v in lens.distortion],
                "ego_SE3_cam": _transform_yaml(calibration.ego_SE3_cam[cam.name]),
            }
        )
    rig: dict[str, Any] = {"cameras": cameras}
    if calibration.ego_SE3_lidar is not None:
        rig["lidar"] = {"ego_SE3_lidar": _transform_yaml(calibration.ego_SE3_lidar)}
    return yaml.safe_dump(rig, sort_keys=False, default_flow_style=None)


def poses_csv_text(poses: dict[int, np.ndarray]) -> str:
    """``poses.csv`` of ``{t_ns: world_SE3_ego}`` in time order, full precision."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(POSES_HEADER)
    for t_ns in sorted(poses):
        transform = _transform_yaml(poses[t_ns])
        values = [*transform["translation_m"], *transform["rotation_wxyz"]]
        writer.writerow([t_ns, *(repr(v) for v in values)])
    return buffer.getvalue()


def _add_to_splits(root: Path, log_id: str, split: str) -> None:
    """``log_id`` in ``split`` of ``root/splits.json`` (and in no other split)."""
    path = root / "splits.json"
    splits: dict[str, list[str]] = json.loads(path.read_text()) if path.is_file() else {}
    if not isinstance(splits, dict):
        raise RosbagError(f"{path}: expected a JSON object of splits, got {type(splits).__name__}")
    for name in list(splits):
        splits[name] = [i for i in splits[name] if i != log_id]
    splits.setdefault(split, []).append(log_id)
    ordered = {name: splits[name] for name in SPLITS if name in splits}
    atomic_write_bytes(path, json.dumps(ordered, indent=1).encode())


def import_rosbag(spec: BagImport, progress: bool = True) -> dict[str, Any]:
    """Write ``spec.bag`` as the rig log ``spec.root/logs/<log_id>`` (module docstring).

    Args:
        spec: the bag, the topics and the output.
        progress: show a progress bar over the image and sweep messages.

    Returns:
        A summary: the log folder, images and sweeps written and skipped (already there),
        poses and cameras.

    Raises:
        MissingPackageError: ``rosbags`` is not installed.
        InputFileMissingError: the bag is not there.
        RosbagError: not a bag; a topic missing (the bag's topics are listed) or of another
            type; a camera without ``CameraInfo``; no poses.
        RosbagMessageError: a tf chain that does not connect (the frames are named), a message
            that cannot be converted.
    """
    if spec.split is not None and spec.split not in SPLITS:
        raise RosbagError(f"--split {spec.split!r}: expected one of {list(SPLITS)}")
    if spec.raw_suffix not in (".png", ".jpg"):
        raise RosbagError(f"raw image format {spec.raw_suffix!r}: expected .png or .jpg")
    reader = _open(Path(spec.bag))
    log = Path(spec.root) / "logs" / spec.log_id
    try:
        reader.open()
    except Exception as err:  # rosbags' reader errors share no base class
        raise RosbagError(f"{spec.bag}: cannot be read as a ROS bag: {err}") from err
    try:
        bag = _Bag(reader, Path(spec.bag))
        _check_topics(bag, spec)
        calibration = _calibration(bag, spec)
        counts = _write_sensors(bag, spec, calibration.lenses, log, progress)
    finally:
        reader.close()
    atomic_write_bytes(log / "rig.yaml", rig_yaml_text(spec, calibration).encode())
    atomic_write_bytes(log / "poses.csv", poses_csv_text(calibration.poses).encode())
    read_rig_yaml(log / "rig.yaml")  # what the datamodule will check, checked now
    read_poses_csv(log / "poses.csv")
    if spec.split is not None:
        _add_to_splits(Path(spec.root), spec.log_id, spec.split)
    return {
        "log": str(log),
        **counts,
        "poses": len(calibration.poses),
        "cameras": [cam.name for cam in spec.cameras],
        "lidar": spec.lidar is not None,
    }


__all__ = [
    "BagImport",
    "CameraTopic",
    "MissingPackageError",
    "RosbagError",
    "RosbagMessageError",
    "camera_topics",
    "import_rosbag",
]
