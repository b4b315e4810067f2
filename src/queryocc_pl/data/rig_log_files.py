"""The files of a rig log, read and validated: ``rig.yaml``, ``poses.csv``, the sensor folders and
the root's ``splits.json`` (the format: docs/datasets.md, "Rig logs")::

    ROOT/
      splits.json                      optional {"train": [log ids], "val": [...], "test": [...]}
      logs/<log_id>/
        rig.yaml                       cameras and lidar calibration
        poses.csv                      timestamp_ns,tx_m,ty_m,tz_m,qw,qx,qy,qz  (world_SE3_ego)
        cameras/<camera_name>/<timestamp_ns>.jpg   (or .png)
        lidar/<timestamp_ns>.npy       optional: float32 (N, 3+) x, y, z[, intensity], lidar frame

A user writes these files by hand or with a script of their own, so everything is checked as
data: unknown and missing keys, wrong lengths, a quaternion that is not unit (refused, not
normalised: :func:`~queryocc_pl.calibration.unit_quaternion_wxyz`), times that do not increase,
files not named by their timestamp. Each error is a :class:`RigLogFileError` naming the file
(and the camera or line) and what was expected.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import yaml
from jaxtyping import Float64, Int64
from PIL import Image
from scipy.spatial.transform import Rotation

from queryocc_pl.calibration import se3_from_translation_quaternion, unit_quaternion_wxyz
from queryocc_pl.errors import InputFileError, InputFileMissingError, QueryOccInputError
from queryocc_pl.geometry.undistortion import DISTORTION_LENGTHS, CameraLens

POSES_HEADER: Final[tuple[str, ...]] = (
    "timestamp_ns", "tx_m", "ty_m", "tz_m", "qw", "qx", "qy", "qz",
)  # fmt: skip
IMAGE_SUFFIXES: Final[tuple[str, ...]] = (".jpg", ".jpeg", ".png")
LIDAR_SUFFIX: Final[str] = ".npy"
SPLITS: Final[tuple[str, ...]] = ("train", "val", "test")
CAMERA_KEYS: Final[frozenset[str]] = frozenset(
    {"name", "model", "width_px", "height_px", "intrinsics", "distortion", "ego_SE3_cam"}
)
#: ``distortion`` may be left out of a pinhole camera
OPTIONAL_CAMERA_KEYS: Final[frozenset[str]] = frozenset({"distortion"})
TRANSFORM_KEYS: Final[frozenset[str]] = frozenset({"translation_m", "rotation_wxyz"})


class RigLogFileError(InputFileError):
    """A rig log file that does not follow the format (the message names the file and what was
    expected)."""


@dataclass(frozen=True)
class RigCamera:
    """One camera of ``rig.yaml``.

    Attributes:
        name: the camera's folder under ``cameras/``.
        lens: model, intrinsics, coefficients and image size.
        ego_SE3_cam: ``(4, 4)`` float64 camera (OpenCV axes: x right, y down, z forward) -> ego.
    """

    name: str
    lens: CameraLens
    ego_SE3_cam: np.ndarray


@dataclass(frozen=True)
class RigCalibration:
    """A log's ``rig.yaml``: its cameras in file order and the lidar extrinsics (None: no lidar)."""

    cameras: tuple[RigCamera, ...]
    ego_SE3_lidar: np.ndarray | None

    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]


def _keys(value: Any, required: frozenset[str], optional: frozenset[str], where: str) -> dict:
    """``value`` as a mapping with exactly the ``required`` keys (and any of ``optional``)."""
    if not isinstance(value, dict):
        raise RigLogFileError(f"{where}: expected a mapping, got {type(value).__name__}")
    missing = sorted(required - optional - set(value))
    unknown = sorted(set(value) - required)
    if missing or unknown:
        raise RigLogFileError(
            f"{where}: {f'missing key(s) {missing}' if missing else ''}"
            f"{'; ' if missing and unknown else ''}{f'unknown key(s) {unknown}' if unknown else ''}"
            f" (expected {sorted(required)})"
        )
    return value


def _numbers(value: Any, length: int | None, where: str) -> list[float]:
    """A list of finite numbers (of ``length`` when given)."""
    ok = isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    )
    if not ok or (length is not None and len(value) != length):
        wanted = f"a list of {length} numbers" if length is not None else "a list of numbers"
        raise RigLogFileError(f"{where}: expected {wanted}, got {value!r}")
    if not np.isfinite(np.asarray(value, dtype=np.float64)).all():
        raise RigLogFileError(f"{where}: non-finite value in {value!r}")
    return [float(v) for v in value]


def _size(value: Any, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise RigLogFileError(f"{where}: expected a positive integer, got {value!r}")
    return value


def _transform(value: Any, where: str) -> np.ndarray:
    """``{translation_m: [x, y, z], rotation_wxyz: [w, x, y, z]}`` -> ``(4, 4)`` float64."""
    fields = _keys(value, TRANSFORM_KEYS, frozenset(), where)
    translation = _numbers(fields["translation_m"], 3, f"{where}.translation_m")
    rotation = _numbers(fields["rotation_wxyz"], 4, f"{where}.rotation_wxyz")
    try:
        return se3_from_translation_quaternion(translation, rotation, where)
    except QueryOccInputError as err:
        raise RigLogFileError(str(err)) from err


def _camera(value: Any, i: int, path: Path) -> RigCamera:
    name = value.get("name") if isinstance(value, dict) else None
    where = f"{path}: cameras[{i}]" + (f" ({name!r})" if isinstance(name, str) else "")
    fields = _keys(value, CAMERA_KEYS, OPTIONAL_CAMERA_KEYS, where)
    if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
        raise RigLogFileError(f"{where}: name must be a folder name under cameras/, got {name!r}")
    model = fields["model"]
    if model not in DISTORTION_LENGTHS:
        raise RigLogFileError(
            f"{where}: model must be one of {list(DISTORTION_LENGTHS)}, got {model!r}"
        )
    if model != "pinhole" and "distortion" not in fields:
        raise RigLogFileError(f"{where}: model {model} needs its distortion coefficients")
    fx, fy, cx, cy = _numbers(fields["intrinsics"], 4, f"{where}.intrinsics")
    distortion = _numbers(fields.get("distortion", []), None, f"{where}.distortion")
    try:
        lens = CameraLens(
            model=model,
            intrinsics=np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]),
            distortion=tuple(distortion),
            width_px=_size(fields["width_px"], f"{where}.width_px"),
            height_px=_size(fields["height_px"], f"{where}.height_px"),
        )
    except QueryOccInputError as err:
        if isinstance(err, RigLogFileError):
            raise
        raise RigLogFileError(f"{where}: {err}") from err
    return RigCamera(name, lens, _transform(fields["ego_SE3_cam"], f"{where}.ego_SE3_cam"))


def read_rig_yaml(path: Path) -> RigCalibration:
    """A log's ``rig.yaml``, validated.

    Raises:
        InputFileMissingError: the file is missing.
        RigLogFileError: not YAML, unknown or missing keys, a wrong number of values or
            distortion coefficients, a non-unit quaternion, duplicate camera names.
    """
    if not path.is_file():
        raise InputFileMissingError(f"rig calibration is missing: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise RigLogFileError(f"{path}: not valid YAML: {err}") from err
    fields = _keys(data, frozenset({"cameras", "lidar"}), frozenset({"lidar"}), str(path))
    cameras_list = fields["cameras"]
    if not isinstance(cameras_list, list) or not cameras_list:
        raise RigLogFileError(f"{path}: cameras must be a non-empty list, got {cameras_list!r}")
    cameras = tuple(_camera(c, i, path) for i, c in enumerate(cameras_list))
    names = [c.name for c in cameras]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise RigLogFileError(f"{path}: camera name(s) {repeated} appear more than once")
    ego_SE3_lidar = None
    if fields.get("lidar") is not None:
        lidar = _keys(fields["lidar"], frozenset({"ego_SE3_lidar"}), frozenset(), f"{path}: lidar")
        ego_SE3_lidar = _transform(lidar["ego_SE3_lidar"], f"{path}: lidar.ego_SE3_lidar")
    return RigCalibration(cameras, ego_SE3_lidar)


def read_poses_csv(
    path: Path,
) -> tuple[Int64[np.ndarray, " _"], Float64[np.ndarray, "_ 4 4"]]:
    """A log's ``poses.csv``: ``world_SE3_ego`` over time, validated.

    Returns:
        ``(n,)`` int64 times (ns, strictly increasing) and ``(n, 4, 4)`` float64 poses.

    Raises:
        InputFileMissingError: the file is missing.
        RigLogFileError: a wrong header, a row that is not 8 numbers (an integer timestamp),
            non-finite values, a non-unit quaternion, or times that do not increase (the line
            is named).
    """
    if not path.is_file():
        raise InputFileMissingError(f"ego poses are missing: {path}")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header = tuple(name.strip() for name in rows[0]) if rows else ()
    if header != POSES_HEADER:
        raise RigLogFileError(
            f"{path}: line 1: header must be {','.join(POSES_HEADER)}, got {','.join(header)!r}"
        )
    times: list[int] = []
    values: list[list[float]] = []
    lines: list[str] = []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            if len(row) != len(POSES_HEADER):
                raise ValueError(f"{len(row)} fields")
            stamp, numbers = int(row[0]), [float(v) for v in row[1:]]
        except ValueError as err:
            raise RigLogFileError(
                f"{path}: line {line}: expected an integer timestamp_ns and 7 numbers, got "
                f"{','.join(row)!r} ({err})"
            ) from err
        if not np.isfinite(numbers).all():
            raise RigLogFileError(f"{path}: line {line}: non-finite value in {','.join(row)!r}")
        if times and stamp <= times[-1]:
            raise RigLogFileError(
                f"{path}: line {line}: timestamp_ns {stamp} is not after the previous row's "
                f"{times[-1]}; rows must be in strictly increasing time"
            )
        times.append(stamp)
        values.append(numbers)
        lines.append(f"line {line}")
    if not times:
        raise RigLogFileError(f"{path}: no pose rows after the header")
    table = np.asarray(values, dtype=np.float64)
    try:
        quat_wxyz = unit_quaternion_wxyz(table[:, 3:], str(path), names=lines)
    except QueryOccInputError as err:
        raise RigLogFileError(str(err)) from err
    poses = np.tile(np.eye(4), (len(times), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    poses[:, :3, 3] = table[:, :3]
    return np.asarray(times, dtype=np.int64), poses


def sensor_files(folder: Path, suffixes: tuple[str, ...]) -> tuple[np.ndarray, list[str]]:
    """The files of a sensor folder named ``<timestamp_ns><suffix>``, in time order.

    Returns:
        ``(n,)`` int64 times and the file names. Files with other suffixes are ignored.

    Raises:
        InputFileMissingError: the folder is missing or holds no such file.
        RigLogFileError: a file not named by an integer timestamp, or two files of one time.
    """
    if not folder.is_dir():
        raise InputFileMissingError(f"sensor folder is missing: {folder}")
    names = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in suffixes)
    if not names:
        raise InputFileMissingError(f"{folder}: no {'/'.join(suffixes)} file")
    stems = [n.rsplit(".", 1)[0] for n in names]
    bad = [n for n, s in zip(names, stems, strict=True) if not s.isdigit()]
    if bad:
        raise RigLogFileError(
            f"{folder / bad[0]}: sensor files must be named <timestamp_ns>{suffixes[0]} "
            f"(integer nanoseconds); {len(bad)} file(s) are not"
        )
    times = np.array([int(s) for s in stems], dtype=np.int64)
    order = np.argsort(times, kind="stable")
    times, names = times[order], [names[i] for i in order]
    same = np.flatnonzero(np.diff(times) == 0)
    if same.size:
        i = int(same[0])
        raise RigLogFileError(
            f"{folder}: {names[i]} and {names[i + 1]} have the same timestamp; one file per time"
        )
    return times, names


def check_image_size(path: Path, camera: RigCamera, rig_path: Path) -> None:
    """``path`` (an image of ``camera``) has the size ``rig.yaml`` gives (only its header is
    read).

    Raises:
        RigLogFileError: another size, or not an image.
    """
    try:
        with Image.open(path) as image:
            width_px, height_px = image.size
    except OSError as err:
        raise RigLogFileError(f"{path}: not a readable image ({err})") from err
    lens = camera.lens
    if (width_px, height_px) != (lens.width_px, lens.height_px):
        raise RigLogFileError(
            f"{path}: image is {width_px}x{height_px} but {rig_path} gives camera "
            f"{camera.name!r} width_px {lens.width_px}, height_px {lens.height_px}"
        )


def read_splits_json(path: Path, log_ids: list[str]) -> dict[str, list[str]]:
    """The root's ``splits.json`` (``{"train": [...], "val": [...], "test": [...]}``, each key
    optional), its ids checked against the logs found (``log_ids``).

    Raises:
        RigLogFileError: not a JSON object of those keys with lists of log ids, or an id that
            is not a folder of ``logs/``.
    """
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RigLogFileError(f"{path}: not valid JSON: {err}") from err
    if not isinstance(data, dict) or set(data) - set(SPLITS):
        found = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise RigLogFileError(f"{path}: expected an object with keys {list(SPLITS)}, got {found}")
    for split, ids in data.items():
        if not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
            raise RigLogFileError(f"{path}: {split!r} must be a list of log ids, got {ids!r}")
        unknown = sorted(set(ids) - set(log_ids))
        if unknown:
            raise RigLogFileError(
                f"{path}: {split!r} names log(s) {unknown[:5]} that are not folders of "
                f"{path.parent / 'logs'}"
            )
    return data
