"""Reading nuPlan log databases with ``sqlite3`` (the devkit is not on PyPI) into a compact index.

A nuPlan log is one SQLite file (``<log name>.db``) whose sensor files live in
``sensor_blobs/<log name>/{CAM_F0,...,MergedPointCloud}/``. The columns read are those of the
devkit's ORM (``nuplan/database/nuplan_db_orm``): tokens are 8-byte BLOBs (printed as hex),
timestamps integer microseconds, ``ego_pose`` is ``global_SE3_ego`` (x, y, z, qw, qx, qy, qz),
``camera`` and ``lidar`` rows hold ``ego_SE3_sensor`` as pickled ``translation`` / ``rotation``
(wxyz) plus, for cameras, a pickled 3x3 ``intrinsic`` and ``distortion``. The images and point
clouds each point at their own ``ego_pose`` row, so every camera pose is the ego pose at that
camera's own capture time.

Pickled columns are read only through :class:`RestrictedUnpickler`, which resolves nothing but
the few globals that numpy arrays, numpy scalars and plain lists/floats need; any other reference
(``os.system``, ``builtins.eval``...) raises :class:`UnsafePickleError` naming table, column and
token, so a crafted database cannot run code.

Keyframes are ``lidar_pc`` rows (20 Hz) taken every ``round(20 / keyframe_hz)``-th; each gets, per
camera channel, the image nearest in time (cameras run at 10 Hz: at most 50 ms away, else the
keyframe is dropped with a warning). Distortion is read and validated but images are used as
pinhole images, as NAVSIM-style camera pipelines do.
"""

from __future__ import annotations

import io
import logging
import pickle
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import yaml
from pyquaternion import Quaternion

from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.sequences import step_in_sequence
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.geometry.se3 import unit_quaternion_wxyz

log = logging.getLogger(__name__)

NUPLAN_CAMERAS: Final[tuple[str, ...]] = (
    "CAM_F0",
    "CAM_R0",
    "CAM_R1",
    "CAM_R2",
    "CAM_B0",
    "CAM_L2",
    "CAM_L1",
    "CAM_L0",
)
MERGED_LIDAR: Final[str] = "MergedPointCloud"
LIDAR_PC_HZ: Final[float] = 20.0
#: An image further than this from its keyframe's lidar_pc is not synchronised (10 Hz cameras).
MAX_IMAGE_GAP_US: Final[int] = 50_000

#: ``(module, name)`` globals a pickled numpy array / list of floats may reference. numpy 1.x
#: writes ``numpy.core``, numpy 2.x ``numpy._core``; protocol 2 encodes bytes via ``_codecs``.
_ALLOWED_GLOBALS: Final[frozenset[tuple[str, str]]] = frozenset(
    {
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("_codecs", "encode"),
        ("builtins", "list"),
        ("builtins", "tuple"),
        ("builtins", "float"),
        ("builtins", "int"),
    }
)


class UnsafePickleError(QueryOccInputError):
    """A pickled column references something other than numpy arrays, lists and floats."""


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that resolves only :data:`_ALLOWED_GLOBALS`.

    Args:
        data: the pickle bytes.
        where: names the value in errors (table, column, token).
    """

    def __init__(self, data: bytes, where: str) -> None:
        super().__init__(io.BytesIO(data))
        self.where = where

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _ALLOWED_GLOBALS:
            raise UnsafePickleError(
                f"{self.where}: the pickle references {module}.{name}, which is not allowed "
                "(only numpy arrays, lists and floats are read from nuPlan databases)"
            )
        return super().find_class(module, name)


def load_pickled_array(blob: bytes | None, shape: tuple[int, ...] | None, where: str) -> np.ndarray:
    """A pickled numeric column as a finite float64 array.

    Args:
        blob: the column's bytes.
        shape: expected shape (``None``: any 1-d length).
        where: ``nuPlan <db> table <t>, column <c>, token <hex>`` for errors.

    Raises:
        UnsafePickleError: the pickle references a disallowed global.
        ValueError: empty, corrupt, non-numeric, wrongly shaped or non-finite value.
    """
    if not blob:
        raise QueryOccInputError(f"{where}: value is empty (NULL)")
    try:
        value = RestrictedUnpickler(bytes(blob), where).load()
    except UnsafePickleError:
        raise
    except Exception as err:  # corrupt pickles raise many kinds of error
        raise QueryOccInputError(f"{where}: corrupt pickle ({type(err).__name__}: {err})") from err
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise QueryOccInputError(f"{where}: expected numbers, got {type(value).__name__}") from err
    if (shape is not None and array.shape != shape) or (shape is None and array.ndim != 1):
        raise QueryOccInputError(f"{where}: expected shape {shape or '(n,)'}, got {array.shape}")
    if not np.isfinite(array).all():
        raise QueryOccInputError(f"{where}: non-finite value {array.tolist()}")
    return array


def _se3(translation: np.ndarray, rotation_wxyz: np.ndarray, where: str) -> np.ndarray:
    """``(4, 4)`` from a translation and a unit ``(w, x, y, z)`` quaternion; a quaternion that is
    not unit (:func:`~queryocc_pl.geometry.se3.unit_quaternion_wxyz`) raises naming ``where``."""
    out = np.eye(4)
    out[:3, :3] = Quaternion(unit_quaternion_wxyz(rotation_wxyz, where)).rotation_matrix
    out[:3, 3] = translation
    return out


def read_log_list(logs: str | Path | list[str]) -> list[str]:
    """Log names from a list, a YAML file (a list, or a mapping with ``log_names`` as NAVSIM's
    scene filters have) or a text file (one name per line, ``#`` comments).

    Raises:
        FileNotFoundError, ValueError: missing file, or no / non-string names (file named).
    """
    if isinstance(logs, list):
        return [str(name) for name in logs]
    path = Path(logs)
    if not path.is_file():
        raise InputFileMissingError(f"log list file is missing: {path}")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        data = yaml.safe_load(text)
        if isinstance(data, dict):
            data = data.get("log_names")
        if not isinstance(data, list) or not all(isinstance(n, str) for n in data):
            raise QueryOccInputError(
                f"{path}: expected a YAML list of log names or a mapping with a 'log_names' list"
            )
        names = data
    else:
        names = [line.split("#", 1)[0].strip() for line in text.splitlines()]
        names = [n for n in names if n]
    if not names:
        raise QueryOccInputError(f"{path}: the log list is empty")
    return names


@dataclass(frozen=True)
class NuPlanKeyframe:
    """One keyframe (a ``lidar_pc``) with its camera images.

    Attributes:
        token: the ``lidar_pc`` token, hex.
        log_name: the log (DB file stem).
        index_in_log: position among the log's keyframes.
        timestamp_us: lidar time (the reference t0 of a sample on this keyframe).
        lidar_filename: point cloud path relative to the sensor root.
        global_SE3_ego: ``(4, 4)`` ego pose at the lidar time.
        cameras: per channel; ``filename`` is relative to the sensor root (and is the
            pseudo-label cache key), ``global_SE3_ego`` the ego pose of the image.
    """

    token: str
    log_name: str
    index_in_log: int
    timestamp_us: int
    lidar_filename: str
    global_SE3_ego: np.ndarray
    cameras: tuple[CameraInfo, ...]


@dataclass
class NuPlanIndex:
    """Keyframes grouped by log, in time order, plus each log's merged-lidar extrinsics."""

    sensor_root: str
    keyframes: list[NuPlanKeyframe] = field(default_factory=list)
    logs: dict[str, list[int]] = field(default_factory=dict)
    ego_SE3_lidar: dict[str, np.ndarray] = field(default_factory=dict)

    def neighbour(self, index: int, offset: int) -> int | None:
        """Index of the keyframe ``offset`` keyframes away in the same log, or None."""
        info = self.keyframes[index]
        return step_in_sequence(self.logs[info.log_name], info.index_in_log, offset)


def _pose_rows(rows: list[tuple[Any, ...]], where: str) -> np.ndarray:
    """``(n, 4, 4)`` from rows ending in ``ego_pose.token, x, y, z, qw, qx, qy, qz``.

    NULL and non-finite values raise, naming the ego pose and the row (column 0) tokens.
    """
    values = np.array(
        [[np.nan if v is None else v for v in r[-7:]] for r in rows], dtype=np.float64
    )
    bad = ~np.isfinite(values.reshape(-1, 7)).all(axis=1)
    if bad.any():
        names = [
            f"{bytes(rows[i][-8]).hex()} (of {bytes(rows[i][0]).hex()})"
            for i in np.flatnonzero(bad)[:5]
        ]
        raise QueryOccInputError(f"{where}: non-finite or NULL ego_pose for token(s) {names}")
    return np.stack(
        [
            _se3(v[:3], v[3:], f"{where} ego_pose {bytes(r[-8]).hex()}")
            for v, r in zip(values, rows, strict=True)
        ]
    )


class NuPlanLogDB:
    """Read-only access to one log database.

    Args:
        path: the ``.db`` file.

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: it lacks a table the loader needs.
    """

    TABLES: Final[tuple[str, ...]] = ("log", "ego_pose", "camera", "image", "lidar", "lidar_pc")

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputFileMissingError(f"nuPlan log database is missing: {self.path}")
        self.connection = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
        tables = {
            r[0]
            for r in self.connection.execute("SELECT name FROM sqlite_master WHERE type='table'")
        }
        missing = [t for t in self.TABLES if t not in tables]
        if missing:
            self.connection.close()
            raise QueryOccInputError(
                f"{self.path}: not a nuPlan log database, table(s) {missing} missing"
            )

    def close(self) -> None:
        self.connection.close()

    def __enter__(self) -> NuPlanLogDB:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _where(self, table: str, column: str, token: bytes) -> str:
        return f"nuPlan {self.path.name} table {table!r}, column {column!r}, token {bytes(token).hex()}"

    def log_name(self) -> str:
        row = self.connection.execute("SELECT logfile FROM log").fetchone()
        return str(row[0]) if row and row[0] else self.path.stem

    def merged_lidar(self) -> tuple[bytes, np.ndarray]:
        """Token and ``(4, 4)`` ``ego_SE3_lidar`` of the ``MergedPointCloud`` lidar."""
        row = self.connection.execute(
            "SELECT token, translation, rotation FROM lidar WHERE channel = ?", (MERGED_LIDAR,)
        ).fetchone()
        if row is None:
            raise QueryOccInputError(f"{self.path}: no {MERGED_LIDAR} row in table 'lidar'")
        token = row[0]
        translation = load_pickled_array(row[1], (3,), self._where("lidar", "translation", token))
        rotation = load_pickled_array(row[2], (4,), self._where("lidar", "rotation", token))
        return token, _se3(translation, rotation, self._where("lidar", "rotation", token))

    def cameras(
        self, channels: tuple[str, ...]
    ) -> dict[str, tuple[bytes, np.ndarray, int, int, np.ndarray]]:
        """Per channel: token, intrinsics ``(3, 3)``, width, height, ``ego_SE3_cam`` ``(4, 4)``."""
        rows = self.connection.execute(
            "SELECT token, channel, intrinsic, translation, rotation, distortion, width, height FROM camera"
        ).fetchall()
        found = {}
        for token, channel, intrinsic, translation, rotation, distortion, width, height in rows:
            if channel not in channels:
                continue
            k = load_pickled_array(intrinsic, (3, 3), self._where("camera", "intrinsic", token))
            if k[0, 0] <= 0 or k[1, 1] <= 0:
                raise QueryOccInputError(
                    f"{self._where('camera', 'intrinsic', token)}: focal lengths must be positive"
                )
            load_pickled_array(distortion, None, self._where("camera", "distortion", token))
            t = load_pickled_array(translation, (3,), self._where("camera", "translation", token))
            q = load_pickled_array(rotation, (4,), self._where("camera", "rotation", token))
            if not (width and height and int(width) > 0 and int(height) > 0):
                raise QueryOccInputError(
                    f"{self._where('camera', 'width', token)}: invalid size {width}x{height}"
                )
            found[channel] = (
                token,
                k,
                int(width),
                int(height),
                _se3(t, q, self._where("camera", "rotation", token)),
            )
        missing = [c for c in channels if c not in found]
        if missing:
            raise QueryOccInputError(
                f"{self.path}: camera channel(s) {missing} not in table 'camera'"
            )
        return found

    def lidar_pcs(self, lidar_token: bytes) -> tuple[list[tuple[Any, ...]], np.ndarray]:
        """Time-ordered ``(token, filename, timestamp)`` rows and their ``(n, 4, 4)`` ego poses."""
        rows, poses = self._rows_with_poses(
            "lidar_pc", "lp.filename", "lp.lidar_token", lidar_token
        )
        return [r[:3] for r in rows], poses

    def images(self, camera_token: bytes) -> tuple[np.ndarray, list[str], np.ndarray]:
        """One camera's images in time order: timestamps ``(m,)``, filenames, ego poses ``(m, 4, 4)``."""
        rows, poses = self._rows_with_poses(
            "image", "i.filename_jpg", "i.camera_token", camera_token
        )
        return np.array([int(r[2]) for r in rows], dtype=np.int64), [str(r[1]) for r in rows], poses

    def _rows_with_poses(
        self, table: str, filename: str, key: str, value: bytes
    ) -> tuple[list[tuple[Any, ...]], np.ndarray]:
        """Rows ``(token, filename, timestamp, ego pose columns...)`` of ``table`` (``lidar_pc``
        as ``lp``, ``image`` as ``i``) whose ``key`` is ``value``, in time order, and their
        ``(n, 4, 4)`` ego poses."""
        alias = filename.split(".")[0]
        rows = self.connection.execute(
            f"SELECT {alias}.token, {filename}, {alias}.timestamp, "
            "e.token, e.x, e.y, e.z, e.qw, e.qx, e.qy, e.qz "
            f"FROM {table} AS {alias} JOIN ego_pose AS e ON {alias}.ego_pose_token = e.token "
            f"WHERE {key} = ? ORDER BY {alias}.timestamp",
            (value,),
        ).fetchall()
        if not rows:
            return rows, np.zeros((0, 4, 4))
        return rows, _pose_rows(rows, f"nuPlan {self.path.name} table '{table}'")


def _index_log(db: NuPlanLogDB, index: NuPlanIndex, stride: int, channels: tuple[str, ...]) -> None:
    name = db.path.stem
    lidar_token, ego_SE3_lidar = db.merged_lidar()
    cameras = db.cameras(channels)
    images = {c: db.images(cameras[c][0]) for c in channels}
    lidar_rows, lidar_poses = db.lidar_pcs(lidar_token)
    index.ego_SE3_lidar[name] = ego_SE3_lidar
    indices: list[int] = []
    dropped = 0
    for k in range(0, len(lidar_rows), stride):
        token, filename, timestamp_us = lidar_rows[k]
        cams = []
        for c in channels:
            times, files, poses = images[c]
            if not len(times):
                break
            j = int(np.argmin(np.abs(times - int(timestamp_us))))
            if abs(int(times[j]) - int(timestamp_us)) > MAX_IMAGE_GAP_US:
                break
            _, intrinsics, width, height, ego_SE3_cam = cameras[c]
            what = f"nuPlan log {name} {c} image {files[j]}"
            camera = (c, files[j], int(times[j]), intrinsics, (width, height), ego_SE3_cam)
            cams.append(CameraInfo.from_nuplan(*camera, poses[j], what))
        if len(cams) < len(channels):
            dropped += 1
            continue
        indices.append(len(index.keyframes))
        index.keyframes.append(
            NuPlanKeyframe(
                token=bytes(token).hex(),
                log_name=name,
                index_in_log=len(indices) - 1,
                timestamp_us=int(timestamp_us),
                lidar_filename=str(filename),
                global_SE3_ego=lidar_poses[k],
                cameras=tuple(cams),
            )
        )
    if dropped:
        log.warning(
            "nuPlan log %s: %d keyframe(s) dropped for lack of synchronised images", name, dropped
        )
    index.logs[name] = indices


def build_nuplan_index(
    db_dir: str | Path,
    sensor_root: str | Path,
    log_names: list[str] | None = None,
    keyframe_hz: float = 2.0,
    channels: tuple[str, ...] = NUPLAN_CAMERAS,
) -> NuPlanIndex:
    """Index the keyframes of the ``<db_dir>/*.db`` logs (only ``log_names`` when given).

    Raises:
        FileNotFoundError: wrong folders.
        ValueError: allow-listed logs without a DB, a bad rate, or invalid rows (named).
    """
    db_dir, sensor_root = Path(db_dir), Path(sensor_root)
    stride = LIDAR_PC_HZ / keyframe_hz if keyframe_hz > 0 else 0.0
    if stride < 1 or abs(stride - round(stride)) > 1e-6:
        raise QueryOccInputError(
            f"keyframe_hz must divide the {LIDAR_PC_HZ:g} Hz nuPlan lidar rate, got {keyframe_hz}"
        )
    for what, folder in (("log database folder", db_dir), ("sensor_blobs folder", sensor_root)):
        if not folder.is_dir():
            raise InputFileMissingError(f"nuPlan {what} not found: {folder}")
    available = {p.stem: p for p in sorted(db_dir.glob("*.db"))}
    if not available:
        raise InputFileMissingError(f"no nuPlan log database (*.db) in {db_dir}")
    names = sorted(available) if log_names is None else list(log_names)
    missing = [n for n in names if n not in available]
    if missing:
        raise QueryOccInputError(
            f"{len(missing)} log(s) of the allow-list have no database in {db_dir}: "
            f"{missing[:5]}{' ...' if len(missing) > 5 else ''}"
        )
    index = NuPlanIndex(sensor_root=str(sensor_root))
    for name in names:
        with NuPlanLogDB(available[name]) as db:
            _index_log(db, index, round(stride), channels)
    return index
