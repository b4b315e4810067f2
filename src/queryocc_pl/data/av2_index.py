"""A compact, picklable index of Argoverse 2 Sensor keyframes, built once through the ``av2`` API.

Layout read (the AV2 Sensor release)::

    <root>/<split>/<log_id>/calibration/{egovehicle_SE3_sensor,intrinsics}.feather
    <root>/<split>/<log_id>/city_SE3_egovehicle.feather
    <root>/<split>/<log_id>/sensors/lidar/<timestamp_ns>.feather
    <root>/<split>/<log_id>/sensors/cameras/<ring camera>/<timestamp_ns>.jpg

Keyframes are the lidar sweeps (10 Hz) taken every ``round(10 / keyframe_hz)``-th sweep, so the
default 2 Hz matches nuScenes keyframes and a temporal offset of one keyframe is 0.5 s as there.
Each keyframe gets, per ring camera, the image nearest in time to the sweep (the ``av2``
``SynchronizationDB`` rule: at most half a 20 Hz frame, 16.7 ms, away); a keyframe for which a
camera has no such image is dropped with a warning. Camera poses are taken at each image's own
timestamp: ``city_SE3_egovehicle`` is sampled every ~5-10 ms, so the pose is the recorded one
when the timestamp is in the table and otherwise interpolated between the two bracketing poses
(linear translation, quaternion slerp); a timestamp more than 50 ms outside the recorded poses is
an error rather than an extrapolation. Everything is validated here (finite values, unit
quaternions -- a quaternion off by more than rounding is refused, not normalised --, positive
focal lengths) so that bad metadata fails at set-up with the log and sensor named.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np
from av2.datasets.sensor.av2_sensor_dataloader import AV2SensorDataLoader
from av2.datasets.sensor.constants import RingCameras
from av2.geometry.geometry import quat_to_mat
from av2.utils.io import read_ego_SE3_sensor, read_feather

from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.sequences import step_in_sequence
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.geometry.se3 import unit_quaternion_wxyz

log = logging.getLogger(__name__)

#: The 7 ring cameras, front first then clockwise (``ring_front_center`` is the portrait one).
AV2_RING_CAMERAS: Final[tuple[str, ...]] = (
    RingCameras.RING_FRONT_CENTER.value,
    RingCameras.RING_FRONT_RIGHT.value,
    RingCameras.RING_SIDE_RIGHT.value,
    RingCameras.RING_REAR_RIGHT.value,
    RingCameras.RING_REAR_LEFT.value,
    RingCameras.RING_SIDE_LEFT.value,
    RingCameras.RING_FRONT_LEFT.value,
)
AV2_SPLITS: Final[tuple[str, ...]] = ("train", "val", "test")
#: The two VLP-32C of the roof; sweeps merge them in the ego frame, ``laser_number`` 0-31 being
#: the upper one and 32-63 the lower (inverted) one (checked on real sweeps: each beam keeps a
#: constant elevation only when seen from its own lidar, see the tests).
UP_LIDAR: Final[str] = "up_lidar"
DOWN_LIDAR: Final[str] = "down_lidar"
LASERS_PER_LIDAR: Final[int] = 32
LIDAR_SWEEP_HZ: Final[float] = 10.0
#: A camera pose may be taken at most this far outside the recorded ego poses.
MAX_POSE_GAP_NS: Final[int] = 50_000_000


@dataclass(frozen=True)
class AV2Keyframe:
    """One keyframe (a lidar sweep) with its ring-camera images.

    Attributes:
        token: ``<log_id>/<lidar timestamp_ns>``.
        log_id: the log.
        index_in_log: position among the log's keyframes.
        lidar_timestamp_ns: sweep time (the reference t0 of a sample built on this keyframe).
        lidar_filename: sweep path relative to the dataset root.
        city_SE3_ego: ``(4, 4)`` float64 ego pose at the sweep time.
        cameras: per ring camera (index order), its image, calibration and pose; ``timestamp_us``
            is the image time in microseconds and ``global_SE3_ego`` the ego pose at it.
    """

    token: str
    log_id: str
    index_in_log: int
    lidar_timestamp_ns: int
    lidar_filename: str
    city_SE3_ego: np.ndarray
    cameras: tuple[CameraInfo, ...]


@dataclass
class AV2Index:
    """Keyframes of one split grouped by log, in time order, plus each log's lidar extrinsics."""

    root: str
    split: str
    #: log id -> (2, 4, 4) extrinsics of the up and the down lidar
    ego_SE3_lidars: dict[str, np.ndarray] = field(default_factory=dict)
    keyframes: list[AV2Keyframe] = field(default_factory=list)
    logs: dict[str, list[int]] = field(default_factory=dict)  # log id -> keyframe indices

    def neighbour(self, index: int, offset: int) -> int | None:
        """Index of the keyframe ``offset`` keyframes away in the same log, or None."""
        info = self.keyframes[index]
        return step_in_sequence(self.logs[info.log_id], info.index_in_log, offset)


def _se3_matrices(quat_wxyz: np.ndarray, translation_m: np.ndarray) -> np.ndarray:
    """``(n, 4, 4)`` float64 from ``(n, 4)`` wxyz quaternions and ``(n, 3)`` translations."""
    out = np.tile(np.eye(4), (len(quat_wxyz), 1, 1))
    out[:, :3, :3] = quat_to_mat(quat_wxyz)
    out[:, :3, 3] = translation_m
    return out


def _check_pose_table(
    quat_wxyz: np.ndarray, translation_m: np.ndarray, names: np.ndarray, what: str
) -> np.ndarray:
    """The table's ``(n, 4)`` quaternions, validated (unit within
    :data:`~queryocc_pl.geometry.se3.UNIT_ROTATION_TOLERANCE`, refused otherwise) and normalised;
    errors name ``what`` (the file) and the first bad rows by ``names``."""
    bad = ~(np.isfinite(quat_wxyz).all(axis=1) & np.isfinite(translation_m).all(axis=1))
    if bad.any():
        raise QueryOccInputError(f"{what}: non-finite pose for {names[bad][:5].tolist()}")
    return unit_quaternion_wxyz(quat_wxyz, what, names)


def read_city_poses(log_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Time-sorted ego poses of a log, validated.

    Returns:
        ``(n,)`` int64 timestamps in ns and ``(n, 4, 4)`` float64 ``city_SE3_ego``.

    Raises:
        FileNotFoundError, ValueError: missing file, or non-finite / non-unit entries (named).
    """
    path = log_dir / "city_SE3_egovehicle.feather"
    if not path.is_file():
        raise InputFileMissingError(f"AV2 ego poses are missing: {path}")
    table = read_feather(path).sort_values("timestamp_ns")
    timestamps_ns = table["timestamp_ns"].to_numpy().astype(np.int64)
    quat = table.loc[:, ["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64)
    translation = table.loc[:, ["tx_m", "ty_m", "tz_m"]].to_numpy(dtype=np.float64)
    quat = _check_pose_table(quat, translation, timestamps_ns, str(path))
    return timestamps_ns, _se3_matrices(quat, translation)


def _slerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly equal: normalised lerp is exact to float precision
        q = q0 + w * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - w) * theta) * q0 + np.sin(w * theta) * q1) / np.sin(theta)


def _quat_wxyz_from_matrix(rotation: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return np.array([w, x, y, z])


def interpolate_pose(
    timestamps_ns: np.ndarray, city_SE3_ego: np.ndarray, query_ns: int, what: str
) -> np.ndarray:
    """Ego pose at ``query_ns``: the recorded one, else interpolated between its neighbours.

    Args:
        timestamps_ns: ``(n,)`` sorted pose times.
        city_SE3_ego: ``(n, 4, 4)`` poses.
        query_ns: wanted time.
        what: names the query in errors.

    Returns:
        ``(4, 4)`` float64 ``city_SE3_ego``.

    Raises:
        ValueError: the query lies more than :data:`MAX_POSE_GAP_NS` outside the recorded poses.
    """
    i = int(np.searchsorted(timestamps_ns, query_ns))
    if i < len(timestamps_ns) and timestamps_ns[i] == query_ns:
        return city_SE3_ego[i].copy()
    if i == 0 or i == len(timestamps_ns):
        nearest = 0 if i == 0 else len(timestamps_ns) - 1
        gap = abs(int(timestamps_ns[nearest]) - int(query_ns))
        if gap > MAX_POSE_GAP_NS:
            raise QueryOccInputError(
                f"{what}: no ego pose within {MAX_POSE_GAP_NS / 1e6:.0f} ms of {query_ns} "
                f"(poses cover {timestamps_ns[0]}..{timestamps_ns[-1]})"
            )
        return city_SE3_ego[nearest].copy()
    t0, t1 = int(timestamps_ns[i - 1]), int(timestamps_ns[i])
    w = (int(query_ns) - t0) / (t1 - t0)
    out = np.eye(4)
    out[:3, 3] = (1 - w) * city_SE3_ego[i - 1, :3, 3] + w * city_SE3_ego[i, :3, 3]
    q = _slerp(
        _quat_wxyz_from_matrix(city_SE3_ego[i - 1, :3, :3]),
        _quat_wxyz_from_matrix(city_SE3_ego[i, :3, :3]),
        w,
    )
    out[:3, :3] = quat_to_mat(q)
    return out


def _sensor_extrinsics(log_dir: Path) -> dict[str, np.ndarray]:
    path = log_dir / "calibration" / "egovehicle_SE3_sensor.feather"
    if not path.is_file():
        raise InputFileMissingError(f"AV2 calibration is missing: {path}")
    table = read_feather(path)
    _check_pose_table(
        table.loc[:, ["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64),
        table.loc[:, ["tx_m", "ty_m", "tz_m"]].to_numpy(dtype=np.float64),
        table["sensor_name"].to_numpy(),
        str(path),
    )
    return {name: pose.transform_matrix for name, pose in read_ego_SE3_sensor(log_dir).items()}


def _camera_calibration(
    loader: AV2SensorDataLoader,
    log_dir: Path,
    cameras: tuple[str, ...],
    extrinsics: dict[str, np.ndarray],
) -> dict[str, tuple[np.ndarray, int, int]]:
    path = log_dir / "calibration" / "intrinsics.feather"
    if not path.is_file():
        raise InputFileMissingError(f"AV2 calibration is missing: {path}")
    known = set(read_feather(path)["sensor_name"])
    out = {}
    for cam in cameras:
        if cam not in known or cam not in extrinsics:
            raise QueryOccInputError(
                f"{log_dir}: camera {cam!r} is not in the calibration feathers"
            )
        pinhole = loader.get_log_pinhole_camera(log_dir.name, cam)
        k = pinhole.intrinsics.K
        if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise QueryOccInputError(f"{path}: invalid intrinsics for {cam}: {k.tolist()}")
        if pinhole.width_px <= 0 or pinhole.height_px <= 0:
            raise QueryOccInputError(
                f"{path}: invalid image size for {cam}: {pinhole.width_px}x{pinhole.height_px}"
            )
        out[cam] = (k, int(pinhole.width_px), int(pinhole.height_px))
    return out


def list_split_logs(root: Path, split: str) -> list[str]:
    """Log ids of ``<root>/<split>``, with a clear error for a wrong root or split."""
    split_dir = root / split
    if not split_dir.is_dir():
        found = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
        raise InputFileMissingError(
            f"AV2 split folder not found: {split_dir} (root {'exists' if root.is_dir() else 'does not exist'}; "
            f"folders found: {found or 'none'}; expected one of {list(AV2_SPLITS)})"
        )
    return sorted(p.name for p in split_dir.iterdir() if p.is_dir())


def build_av2_index(
    root: str | Path,
    split: str,
    log_ids: list[str] | None = None,
    keyframe_hz: float = 2.0,
    cameras: tuple[str, ...] = AV2_RING_CAMERAS,
) -> AV2Index:
    """Index the keyframes of ``<root>/<split>`` (only ``log_ids`` when given).

    Args:
        root: the dataset root holding ``train/``, ``val/``, ``test/``.
        split: the split folder.
        log_ids: allow-list of logs (default all of the split).
        keyframe_hz: keyframe rate; must divide the 10 Hz sweep rate (10, 5, 2, 1, ...).
        cameras: the cameras of every keyframe, in order.

    Raises:
        FileNotFoundError: wrong root/split, missing calibration or poses, or a camera with no
            image at all in a log (named).
        ValueError: unknown logs in the allow-list, a bad rate, or invalid calibration/poses.
    """
    root = Path(root)
    stride = LIDAR_SWEEP_HZ / keyframe_hz if keyframe_hz > 0 else 0.0
    if stride < 1 or abs(stride - round(stride)) > 1e-6:
        raise QueryOccInputError(
            f"keyframe_hz must divide the {LIDAR_SWEEP_HZ:g} Hz AV2 sweep rate, got {keyframe_hz}"
        )
    available = list_split_logs(root, split)
    if log_ids is None:
        log_ids = available
    missing = sorted(set(log_ids) - set(available))
    if missing:
        raise QueryOccInputError(
            f"{len(missing)} log(s) of the allow-list are not in {root / split}: "
            f"{missing[:5]}{' ...' if len(missing) > 5 else ''}"
        )
    split_dir = root / split
    loader = AV2SensorDataLoader(split_dir, split_dir)
    index = AV2Index(root=str(root), split=split)
    for log_id in log_ids:
        log_dir = split_dir / log_id
        extrinsics = _sensor_extrinsics(log_dir)
        for lidar in (UP_LIDAR, DOWN_LIDAR):
            if lidar not in extrinsics:
                raise QueryOccInputError(
                    f"{log_dir}: {lidar} is not in egovehicle_SE3_sensor.feather"
                )
        index.ego_SE3_lidars[log_id] = np.stack([extrinsics[UP_LIDAR], extrinsics[DOWN_LIDAR]])
        calibration = _camera_calibration(loader, log_dir, cameras, extrinsics)
        for cam in cameras:
            if not loader.get_ordered_log_cam_fpaths(log_id, cam):
                raise InputFileMissingError(
                    f"AV2 log {log_id}: no image at all in {log_dir / 'sensors' / 'cameras' / cam}"
                )
        pose_ts, poses = read_city_poses(log_dir)
        sweeps = loader.get_ordered_log_lidar_timestamps(log_id)[:: round(stride)]
        indices: list[int] = []
        dropped = 0
        for lidar_ns in sweeps:
            cams = []
            for cam in cameras:
                image = loader.get_closest_img_fpath(log_id, cam, lidar_ns)
                if image is None:
                    break
                pose_what = f"AV2 log {log_id} {cam} image"
                city_SE3_ego = interpolate_pose(pose_ts, poses, int(image.stem), pose_what)
                what = f"{pose_what} {image.name}"
                filename = image.relative_to(root).as_posix()
                cams.append(
                    CameraInfo.from_av2(
                        filename, calibration[cam], extrinsics[cam], city_SE3_ego, what
                    )
                )
            if len(cams) < len(cameras):  # a camera without an image near this sweep
                dropped += 1
                continue
            keyframe = len(index.keyframes)
            index.keyframes.append(
                AV2Keyframe(
                    token=f"{log_id}/{lidar_ns}",
                    log_id=log_id,
                    index_in_log=len(indices),
                    lidar_timestamp_ns=int(lidar_ns),
                    lidar_filename=(
                        Path(split) / log_id / "sensors" / "lidar" / f"{lidar_ns}.feather"
                    ).as_posix(),
                    city_SE3_ego=interpolate_pose(
                        pose_ts, poses, lidar_ns, f"AV2 log {log_id} sweep"
                    ),
                    cameras=tuple(cams),
                )
            )
            indices.append(keyframe)
        if dropped:
            log.warning(
                "AV2 log %s: %d keyframe(s) dropped for lack of a synchronised ring image",
                log_id,
                dropped,
            )
        index.logs[log_id] = indices
    return index
