"""simtown -> ROS bags: each scene's rig log (:mod:`simtown.export_rig`) recorded as a ROS 2 bag
(rosbag2 folder, sqlite3 or mcap storage) or a ROS 1 ``.bag``, written with ``rosbags``' writers
and message types (ROS 2 Humble's; ROS 1 Noetic's). ``queryocc-import rosbag`` reads them back.

Layout written::

    <out>/scene-NNNN/                 rosbag2 folder (metadata.yaml + .db3 or .mcap)
    <out>/scene-NNNN.bag              instead, for ROS 1
    <out>/splits.json                 {"train": [scene names], "val": [...]}
    <out>/SIMTOWN.json                written last (see export_common)

Topics of each bag (every stamp is the rig log's file time, the bag's log time the same):

    /tf_static                      tf2_msgs/TFMessage: base_link -> <CAM> (x forward, y left,
                                    z up) -> <CAM>_optical_frame (x right, y down, z forward),
                                    base_link -> LIDAR_TOP
    /<CAM>/image_raw/compressed     sensor_msgs/CompressedImage: the rig log's JPEG bytes
    /<CAM>/camera_info              sensor_msgs/CameraInfo, one per image: K (OpenCV pixel
                                    convention), D, plumb_bob / rational_polynomial / equidistant
    /odom                           nav_msgs/Odometry odom -> base_link at every poses.csv row
    /tf                             tf2_msgs/TFMessage odom -> base_link at the same times
    /LIDAR_TOP/points               sensor_msgs/PointCloud2 x y z intensity float32, lidar frame

The camera's body frame between ``base_link`` and its optical frame makes ``ego_SE3_cam`` a chain
of two transforms, as a real robot description has it.
"""

from __future__ import annotations

import csv
import json
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Final

import numpy as np
import yaml
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from queryocc_pl.atomic_io import atomic_write_bytes
from queryocc_pl.data.rig_log_files import read_poses_csv, read_rig_yaml, sensor_files
from queryocc_pl.geometry.undistortion import CameraLens, opencv_camera_matrix
from simtown.config import SimConfig
from simtown.export_common import export_parameters, export_status, finish_export
from simtown.export_rig import export_rig

FORMATS: Final[dict[str, int]] = {"rosbag2": 2, "rosbag1": 1}
STORAGES: Final[dict[str, StoragePlugin]] = {
    "sqlite3": StoragePlugin.SQLITE3,
    "mcap": StoragePlugin.MCAP,
}
BASE_FRAME: Final[str] = "base_link"
WORLD_FRAME: Final[str] = "odom"
ODOMETRY_TOPIC: Final[str] = "/odom"
LIDAR_TOPIC: Final[str] = "/LIDAR_TOP/points"
LIDAR_FRAME: Final[str] = "LIDAR_TOP"
#: the rotation of a camera's optical frame (x right, y down, z forward) in its body frame
#: (x forward, y left, z up): REP 103
LINK_R_OPTICAL: Final[np.ndarray] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
#: ROS 1 Noetic's store lacks tf2_msgs; its definition, as tf2_msgs/msg/TFMessage.msg has it
_TF_MESSAGE_MSG: Final[str] = "geometry_msgs/TransformStamped[] transforms"
#: rig model (and number of coefficients) -> CameraInfo.distortion_model
_ROS_MODELS: Final[dict[tuple[str, int], str]] = {
    ("pinhole", 0): "plumb_bob",
    ("opencv", 4): "plumb_bob",
    ("opencv", 5): "plumb_bob",
    ("opencv", 8): "rational_polynomial",
    ("fisheye", 4): "equidistant",
}


def image_topic(camera: str) -> str:
    return f"/{camera}/image_raw/compressed"


def info_topic(camera: str) -> str:
    return f"/{camera}/camera_info"


class _Messages:
    """Builds and serialises the messages of one ROS version from ``rosbags.typesys``."""

    def __init__(self, ros_version: int) -> None:
        self.ros1 = ros_version == 1
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if self.ros1:
            self.store.register(get_types_from_msg(_TF_MESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
        self.types = self.store.types

    def serialize(self, msg: Any) -> bytes:
        if self.ros1:
            return bytes(self.store.serialize_ros1(msg, msg.__msgtype__))
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    def header(self, t_ns: int, frame_id: str) -> Any:
        stamp = self.types["builtin_interfaces/msg/Time"](
            sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
        )
        fields = {"seq": 0} if self.ros1 else {}
        return self.types["std_msgs/msg/Header"](**fields, stamp=stamp, frame_id=frame_id)

    def _pose_parts(self, translation: list[float], rotation_wxyz: list[float]) -> tuple:
        w, x, y, z = rotation_wxyz
        quaternion = self.types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)
        return translation, quaternion

    def transform(
        self, t_ns: int, parent: str, child: str, translation: list[float], wxyz: list[float]
    ) -> Any:
        translation, rotation = self._pose_parts(translation, wxyz)
        vector = self.types["geometry_msgs/msg/Vector3"](*translation)
        transform = self.types["geometry_msgs/msg/Transform"](translation=vector, rotation=rotation)
        return self.types["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_ns, parent), child_frame_id=child, transform=transform
        )

    def tf(self, transforms: list[Any]) -> Any:
        return self.types["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def odometry(self, t_ns: int, translation: list[float], wxyz: list[float]) -> Any:
        translation, rotation = self._pose_parts(translation, wxyz)
        point = self.types["geometry_msgs/msg/Point"](*translation)
        pose = self.types["geometry_msgs/msg/Pose"](position=point, orientation=rotation)
        vector = self.types["geometry_msgs/msg/Vector3"]
        twist = self.types["geometry_msgs/msg/Twist"](
            linear=vector(0, 0, 0), angular=vector(0, 0, 0)
        )
        covariance = np.zeros(36, dtype=np.float64)
        return self.types["nav_msgs/msg/Odometry"](
            header=self.header(t_ns, WORLD_FRAME),
            child_frame_id=BASE_FRAME,
            pose=self.types["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose, covariance=covariance
            ),
            twist=self.types["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist, covariance=covariance.copy()
            ),
        )

    def compressed_image(self, t_ns: int, frame_id: str, data: bytes) -> Any:
        return self.types["sensor_msgs/msg/CompressedImage"](
            header=self.header(t_ns, frame_id),
            format="jpeg",
            data=np.frombuffer(data, dtype=np.uint8),
        )

    def camera_info(self, t_ns: int, frame_id: str, lens: CameraLens) -> Any:
        """``CameraInfo`` of a raw (unrectified) image: ``K`` in OpenCV's pixel convention."""
        k = opencv_camera_matrix(lens.intrinsics)
        model = _ROS_MODELS[(lens.model, len(lens.distortion))]
        d = np.zeros(5) if lens.model == "pinhole" else np.asarray(lens.distortion, np.float64)
        p = np.concatenate([k, np.zeros((3, 1))], axis=1)
        roi = self.types["sensor_msgs/msg/RegionOfInterest"](0, 0, 0, 0, False)
        values = {"d": d, "k": k.reshape(9), "r": np.eye(3).reshape(9), "p": p.reshape(12)}
        if self.ros1:
            values = {name.upper(): value for name, value in values.items()}
        return self.types["sensor_msgs/msg/CameraInfo"](
            header=self.header(t_ns, frame_id),
            height=lens.height_px,
            width=lens.width_px,
            distortion_model=model,
            **values,
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def point_cloud(self, t_ns: int, points: np.ndarray) -> Any:
        """x, y, z, intensity float32 points (one row of ``n`` points)."""
        field = self.types["sensor_msgs/msg/PointField"]
        float32 = 7  # sensor_msgs/PointField.FLOAT32
        fields = [
            field(name, 4 * i, float32, 1) for i, name in enumerate(["x", "y", "z", "intensity"])
        ]
        data = np.ascontiguousarray(points[:, :4], dtype="<f4")
        return self.types["sensor_msgs/msg/PointCloud2"](
            header=self.header(t_ns, LIDAR_FRAME),
            height=1,
            width=len(data),
            fields=fields,
            is_bigendian=False,
            point_step=16,
            row_step=16 * len(data),
            data=data.view(np.uint8).reshape(-1),
            is_dense=True,
        )


def _wxyz(rotation: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    sign = -1.0 if w < 0 else 1.0
    return [float(sign * v) for v in (w, x, y, z)]


def _static_transforms(messages: _Messages, rig: dict, t_ns: int) -> list[Any]:
    """base_link -> camera body -> camera optical frame, base_link -> lidar."""
    transforms = []
    for cam in rig["cameras"]:
        extrinsics = cam["ego_SE3_cam"]
        w, x, y, z = extrinsics["rotation_wxyz"]
        ego_R_optical = Rotation.from_quat([x, y, z, w]).as_matrix()
        ego_R_link = ego_R_optical @ LINK_R_OPTICAL.T
        name = cam["name"]
        translation = [float(v) for v in extrinsics["translation_m"]]
        transforms.append(
            messages.transform(t_ns, BASE_FRAME, name, translation, _wxyz(ego_R_link))
        )
        transforms.append(
            messages.transform(
                t_ns, name, f"{name}_optical_frame", [0.0, 0.0, 0.0], _wxyz(LINK_R_OPTICAL)
            )
        )
    if rig.get("lidar"):
        lidar = rig["lidar"]["ego_SE3_lidar"]
        transforms.append(
            messages.transform(
                t_ns, BASE_FRAME, LIDAR_FRAME, lidar["translation_m"], lidar["rotation_wxyz"]
            )
        )
    return transforms


def _log_messages(log_dir: Path, messages: _Messages) -> Iterator[tuple[int, str, Callable]]:
    """``(t_ns, topic, make)`` of every message of the log, ``make()`` building it when
    written."""
    rig = yaml.safe_load((log_dir / "rig.yaml").read_text())
    calibration = read_rig_yaml(log_dir / "rig.yaml")  # validated, with the lenses
    times, _ = read_poses_csv(log_dir / "poses.csv")  # validated
    with (log_dir / "poses.csv").open(newline="") as f:
        rows = [[float(v) for v in row[1:]] for row in list(csv.reader(f))[1:] if row]
    start_ns = int(times[0])
    yield start_ns, "/tf_static", lambda: messages.tf(_static_transforms(messages, rig, start_ns))
    for t_ns, row in zip(times.tolist(), rows, strict=True):
        yield t_ns, ODOMETRY_TOPIC, lambda t=t_ns, r=row: messages.odometry(t, r[:3], r[3:])
        yield (
            t_ns,
            "/tf",
            lambda t=t_ns, r=row: messages.tf(
                [messages.transform(t, WORLD_FRAME, BASE_FRAME, r[:3], r[3:])]
            ),
        )
    for camera in calibration.cameras:
        frame = f"{camera.name}_optical_frame"
        folder = log_dir / "cameras" / camera.name
        cam_times, names = sensor_files(folder, (".jpg",))
        for t_ns, name in zip(cam_times.tolist(), names, strict=True):
            yield (
                t_ns,
                image_topic(camera.name),
                lambda t=t_ns, p=folder / name, f=frame: messages.compressed_image(
                    t, f, p.read_bytes()
                ),
            )
            yield (
                t_ns,
                info_topic(camera.name),
                lambda t=t_ns, f=frame, c=camera: messages.camera_info(t, f, c.lens),
            )
    if (log_dir / "lidar").is_dir():
        sweep_times, names = sensor_files(log_dir / "lidar", (".npy",))
        for t_ns, name in zip(sweep_times.tolist(), names, strict=True):
            path = log_dir / "lidar" / name
            yield t_ns, LIDAR_TOPIC, lambda t=t_ns, p=path: messages.point_cloud(t, np.load(p))


def rig_log_to_bag(
    log_dir: Path, bag: Path, ros_version: int = 2, storage: str = "sqlite3"
) -> Path:
    """Record the rig log ``log_dir`` as the bag ``bag`` (module docstring: topics and frames).

    Args:
        log_dir: a rig log folder (rig.yaml, poses.csv, cameras/, lidar/).
        bag: the rosbag2 folder (``ros_version`` 2) or ``.bag`` file (1) to create; it must not
            exist.
        ros_version: 2 (rosbag2, ROS 2 Humble types) or 1 (ROS 1 Noetic types).
        storage: rosbag2 storage, ``sqlite3`` or ``mcap``.

    Returns:
        ``bag``.
    """
    messages = _Messages(ros_version)
    stream = sorted(_log_messages(log_dir, messages), key=lambda item: item[0])
    if ros_version == 1:
        writer: Any = Writer1(bag)
    else:
        writer = Writer2(bag, version=Writer2.VERSION_LATEST, storage_plugin=STORAGES[storage])
    connections: dict[str, Any] = {}
    with writer:
        for t_ns, topic, make in stream:
            msg = make()
            if topic not in connections:
                connections[topic] = writer.add_connection(
                    topic, msg.__msgtype__, typestore=messages.store
                )
            writer.write(connections[topic], t_ns, messages.serialize(msg))
    return bag


def export_rosbag(
    config: SimConfig,
    out: Path,
    fmt: str = "rosbag2",
    distorted: bool = False,
    storage: str = "sqlite3",
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Write every scene of ``config`` as a bag in ``out`` (module docstring), from a rig export
    made in a temporary folder under ``out`` (removed at the end).

    Args:
        config: the simtown parameters.
        out: the folder of the bags.
        fmt: ``rosbag2`` or ``rosbag1``.
        distorted: record the cameras through lenses (:mod:`simtown.lens_distortion`).
        storage: rosbag2 storage, ``sqlite3`` or ``mcap``.
        progress: called with 1 after each scene.

    Returns:
        ``out``. A finished export with the same parameters is left as is; each bag is written
        under ``out/.partial`` and moved when complete, so a rerun redoes only missing ones.

    Raises:
        ValueError: an unknown ``fmt`` or ``storage``, or ``out`` holds an export made with other
            parameters.
    """
    if fmt not in FORMATS or storage not in STORAGES:
        raise ValueError(
            f"format {fmt!r}, storage {storage!r}: expected one of {list(FORMATS)} and "
            f"{list(STORAGES)}"
        )
    out = Path(out)
    ros_version = FORMATS[fmt]
    extra = {"distorted": distorted} | ({"storage": storage} if ros_version == 2 else {})
    parameters = export_parameters(config, fmt, **extra)
    if export_status(out, parameters):
        return out
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out, prefix=".rig-") as rig_dir:
        rig_root = export_rig(config, Path(rig_dir), distorted=distorted)
        splits = json.loads((rig_root / "splits.json").read_text())
        for name in sorted((rig_root / "logs").iterdir()):
            final = out / (f"{name.name}.bag" if ros_version == 1 else name.name)
            if not final.exists():
                partial = out / ".partial" / final.name
                shutil.rmtree(partial, ignore_errors=True)
                partial.unlink(missing_ok=True)
                partial.parent.mkdir(parents=True, exist_ok=True)
                rig_log_to_bag(name, partial, ros_version, storage)
                partial.rename(final)
            if progress is not None:
                progress(1)
    shutil.rmtree(out / ".partial", ignore_errors=True)
    atomic_write_bytes(out / "splits.json", json.dumps(splits, indent=1).encode())
    finish_export(out, parameters)
    return out
