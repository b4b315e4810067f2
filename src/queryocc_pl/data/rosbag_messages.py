"""ROS messages, as the ``rosbags`` package deserialises them, turned into the rig-log format's
values: stamps in nanoseconds, ``CameraInfo`` as a :class:`CameraLens`, images as file bytes,
``PointCloud2`` as a float32 array, ``TransformStamped`` as ``(4, 4)`` matrices and a tree of
static frames that composes ``base_SE3_frame`` chains.

The functions take the message objects duck-typed (attribute access only) and never import
``rosbags``: ROS 1 and ROS 2 messages differ only in ``CameraInfo``'s field case (``K`` / ``k``),
which :func:`camera_lens` reads either way. Conventions converted here (docs/datasets.md, "From a
ROS bag"):

- ROS quaternions are ``(x, y, z, w)``, the rig format's ``(w, x, y, z)``;
- ``CameraInfo.K`` is in OpenCV's pixel convention (top-left pixel centre at ``(0, 0)``), the rig
  format's at ``(0.5, 0.5)``: ``cx`` and ``cy`` get ``+0.5``;
- ROS optical frames (``*_optical_frame``) are x right, y down, z forward: the rig format's camera
  axes, so ``ego_SE3_cam`` is the tf chain from the base frame to the image's ``frame_id``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Final

import cv2
import numpy as np
from jaxtyping import Float32, Float64

from queryocc_pl.calibration import unit_quaternion_wxyz
from queryocc_pl.errors import InputFileError, QueryOccInputError
from queryocc_pl.geometry.undistortion import CameraLens

#: ``CameraInfo.distortion_model`` -> the rig format's model
DISTORTION_MODELS: Final[dict[str, str]] = {
    "plumb_bob": "opencv",
    "rational_polynomial": "opencv",
    "equidistant": "fisheye",
}
#: ``PointField.datatype`` -> NumPy scalar type (sensor_msgs/PointField constants 1..8)
POINT_FIELD_TYPES: Final[dict[int, str]] = {
    1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8",
}  # fmt: skip
#: raw ``sensor_msgs/Image`` encodings read -> (channels, OpenCV conversion to BGR or None)
RAW_ENCODINGS: Final[dict[str, tuple[int, int | None]]] = {
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "bgr8": (3, None),
    "mono8": (1, None),
}
_JPEG_MAGIC: Final[bytes] = b"\xff\xd8\xff"
_PNG_MAGIC: Final[bytes] = b"\x89PNG\r\n\x1a\n"


class RosbagMessageError(InputFileError):
    """A message of the bag that cannot be converted (the message names the topic and stamp)."""


def stamp_ns(header: Any) -> int:
    """``header.stamp`` (``sec``, ``nanosec``) as integer nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def se3_from_ros(translation: Any, rotation: Any, where: str) -> Float64[np.ndarray, "4 4"]:
    """``(4, 4)`` float64 of a ROS ``Vector3``/``Point`` and an ``(x, y, z, w)`` ``Quaternion``.

    The quaternion must be unit to :data:`~queryocc_pl.calibration.UNIT_ROTATION_TOLERANCE`
    (then normalised: float32 drivers round it).

    Raises:
        RosbagMessageError: naming ``where``, for a non-finite value or a non-unit quaternion.
    """
    wxyz = [rotation.w, rotation.x, rotation.y, rotation.z]
    try:
        w, x, y, z = unit_quaternion_wxyz(wxyz, where)
    except QueryOccInputError as err:
        raise RosbagMessageError(str(err)) from err
    out = np.eye(4)
    out[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    out[:3, 3] = [translation.x, translation.y, translation.z]
    if not np.isfinite(out).all():
        raise RosbagMessageError(f"{where}: non-finite translation {out[:3, 3].tolist()}")
    return out


def _camera_info_field(msg: Any, name: str) -> np.ndarray:
    """``d``/``k`` of a ROS 2 ``CameraInfo`` or ``D``/``K`` of a ROS 1 one."""
    value = getattr(msg, name, None)
    if value is None:
        value = getattr(msg, name.upper())
    return np.asarray(value, dtype=np.float64)


def camera_lens(msg: Any, where: str) -> CameraLens:
    """The rig format's lens of a ``sensor_msgs/CameraInfo``.

    ``plumb_bob`` / ``rational_polynomial`` become ``opencv`` (4, 5 or 8 coefficients), all-zero
    (or no) coefficients ``pinhole``, ``equidistant`` ``fisheye`` (k1..k4); ``K``'s principal
    point moves by +0.5 px (module docstring).

    Raises:
        RosbagMessageError: naming ``where``: an unknown distortion model, a skewed ``K``, a zero
            image size or coefficients the model does not take.
    """
    k = _camera_info_field(msg, "k")
    d = _camera_info_field(msg, "d")
    model_name = str(msg.distortion_model)
    if k.shape != (9,) or k[1] != 0 or k[3] != 0 or k[6:].tolist() != [0.0, 0.0, 1.0]:
        raise RosbagMessageError(
            f"{where}: K must be [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew), got {k.tolist()}"
        )
    if d.size == 0 or not d.any():
        model, distortion = "pinhole", ()
    elif model_name in DISTORTION_MODELS:
        model, distortion = DISTORTION_MODELS[model_name], tuple(float(v) for v in d)
    else:
        raise RosbagMessageError(
            f"{where}: distortion_model {model_name!r} is not read; expected one of "
            f"{list(DISTORTION_MODELS)} (or all-zero D for a pinhole camera)"
        )
    intrinsics = np.array([[k[0], 0.0, k[2] + 0.5], [0.0, k[4], k[5] + 0.5], [0.0, 0.0, 1.0]])
    try:
        return CameraLens(model, intrinsics, distortion, int(msg.width), int(msg.height))
    except QueryOccInputError as err:
        raise RosbagMessageError(f"{where} ({model_name}): {err}") from err


def image_file(msg: Any, raw_suffix: str, where: str) -> tuple[bytes, str]:
    """An image message as the bytes of its file and the suffix (``.jpg`` / ``.png``).

    A ``sensor_msgs/CompressedImage`` (it has ``format``) keeps its JPEG or PNG bytes as they are
    (recognised by their signature); a raw ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``mono8``,
    rows of ``step`` bytes) is encoded by OpenCV as ``raw_suffix``.

    Raises:
        RosbagMessageError: naming ``where``: compressed bytes neither JPEG nor PNG, another raw
            encoding, or data shorter than ``height * step``.
    """
    data = np.asarray(msg.data, dtype=np.uint8)
    if hasattr(msg, "format"):
        head = data[:8].tobytes()
        if head.startswith(_JPEG_MAGIC):
            return data.tobytes(), ".jpg"
        if head.startswith(_PNG_MAGIC):
            return data.tobytes(), ".png"
        raise RosbagMessageError(
            f"{where}: CompressedImage (format {msg.format!r}) holds neither JPEG nor PNG bytes"
        )
    encoding = str(msg.encoding)
    if encoding not in RAW_ENCODINGS:
        raise RosbagMessageError(
            f"{where}: Image encoding {encoding!r} is not read; expected one of "
            f"{list(RAW_ENCODINGS)}"
        )
    channels, conversion = RAW_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if step < width * channels or data.size < height * step:
        raise RosbagMessageError(
            f"{where}: Image {width}x{height} {encoding} with step {step} needs "
            f"{height * step} bytes, got {data.size}"
        )
    pixels = data[: height * step].reshape(height, step)[:, : width * channels]
    pixels = pixels.reshape(height, width, channels)
    if conversion is not None:
        pixels = cv2.cvtColor(pixels, conversion)
    ok, encoded = cv2.imencode(raw_suffix, pixels)
    if not ok:
        raise RosbagMessageError(f"{where}: OpenCV could not encode the image as {raw_suffix}")
    return encoded.tobytes(), raw_suffix


def point_cloud(msg: Any, where: str) -> Float32[np.ndarray, "p c"]:
    """A ``sensor_msgs/PointCloud2`` as float32 ``(n, 3)`` x, y, z or ``(n, 4)`` with intensity,
    in the cloud's frame; points with a non-finite coordinate are dropped.

    The fields are read by name, offset and datatype with a NumPy structured dtype of
    ``point_step`` bytes (either byte order; ``row_step`` padding skipped).

    Raises:
        RosbagMessageError: naming ``where``: no x, y or z field, a field of an unknown datatype
            or count > 1, or data shorter than ``height * row_step``.
    """
    fields = {str(f.name): f for f in msg.fields}
    wanted = [n for n in ("x", "y", "z", "intensity") if n in fields]
    if wanted[:3] != ["x", "y", "z"]:
        raise RosbagMessageError(
            f"{where}: PointCloud2 needs fields x, y, z; it has {sorted(fields)}"
        )
    order = ">" if msg.is_bigendian else "<"
    formats = []
    for name in wanted:
        f = fields[name]
        if int(f.datatype) not in POINT_FIELD_TYPES or int(f.count) != 1:
            raise RosbagMessageError(
                f"{where}: PointCloud2 field {name!r} has datatype {f.datatype}, count {f.count}; "
                f"expected one value of a sensor_msgs/PointField type 1..8"
            )
        formats.append(order + POINT_FIELD_TYPES[int(f.datatype)])
    dtype = np.dtype(
        {
            "names": wanted,
            "formats": formats,
            "offsets": [int(fields[n].offset) for n in wanted],
            "itemsize": int(msg.point_step),
        }
    )
    height, width, row_step = int(msg.height), int(msg.width), int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < height * row_step or row_step < width * dtype.itemsize:
        raise RosbagMessageError(
            f"{where}: PointCloud2 of {height}x{width} points, point_step {msg.point_step}, "
            f"row_step {row_step} needs {height * row_step} bytes, got {data.size}"
        )
    rows = data[: height * row_step].reshape(height, row_step)[:, : width * dtype.itemsize]
    points = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    out = np.stack([points[n].astype(np.float32) for n in wanted], axis=1)
    return out[np.isfinite(out[:, :3]).all(axis=1)]


@dataclass
class FrameTree:
    """Fixed transforms between frames (``/tf_static``, and ``/tf`` edges kept as fixed), to
    compose ``base_SE3_frame`` for the sensors.

    Attributes:
        parent_SE3_child: ``{(parent, child): (4, 4)}``, the first transform seen per edge.
    """

    parent_SE3_child: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)

    def add(self, parent: str, child: str, parent_SE3_child: np.ndarray) -> None:
        """Record an edge (a later transform of the same edge is ignored)."""
        self.parent_SE3_child.setdefault((parent, child), parent_SE3_child)

    def frames(self) -> set[str]:
        """Every frame named by an edge."""
        return {frame for edge in self.parent_SE3_child for frame in edge}

    def connected(self, frame: str) -> set[str]:
        """The frames linked to ``frame`` by a chain of edges (``frame`` included)."""
        return set(self._paths(frame))

    def _paths(self, start: str) -> dict[str, np.ndarray]:
        """``start_SE3_frame`` for every frame reachable from ``start`` (breadth first, edges
        used in either direction)."""
        neighbours: dict[str, list[tuple[str, np.ndarray]]] = {}
        for (parent, child), transform in self.parent_SE3_child.items():
            neighbours.setdefault(parent, []).append((child, transform))
            neighbours.setdefault(child, []).append((parent, np.linalg.inv(transform)))
        found = {start: np.eye(4)}
        queue = deque([start])
        while queue:
            frame = queue.popleft()
            for other, frame_SE3_other in neighbours.get(frame, []):
                if other not in found:
                    found[other] = found[frame] @ frame_SE3_other
                    queue.append(other)
        return found

    def chain(self, base: str, frame: str, what: str) -> Float64[np.ndarray, "4 4"]:
        """``base_SE3_frame`` composed along the tree.

        Raises:
            RosbagMessageError: no chain joins the two frames (``what`` says whose frame it is;
                the message lists the frames that ``base`` reaches and those it does not).
        """
        paths = self._paths(base)
        if frame not in paths:
            others = sorted(self.frames() - set(paths))
            raise RosbagMessageError(
                f"no tf chain from base frame {base!r} to {frame!r} ({what}): {base!r} reaches "
                f"{sorted(paths)}; not connected to it: {others or 'none'} (is /tf_static "
                "recorded? --base-frame names the vehicle frame)"
            )
        return paths[frame]
