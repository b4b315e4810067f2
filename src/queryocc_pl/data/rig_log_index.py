"""A compact, picklable index of rig-log keyframes: a user's own recordings, any cameras, any
sizes, lens distortion, sensors not triggered together.

Keyframes (docs/datasets.md, "Rig logs"): one sensor's clock makes them, the ``reference`` (the
lidar when the log has sweeps, else the first camera of ``rig.yaml``; any camera name or
``"lidar"`` when given). The first reference frame is a keyframe, then each first reference
frame at least ``1 / keyframe_hz`` minus half a reference period after the previous keyframe, so
a 10 Hz lidar at 2 Hz keyframes gives every 5th sweep and a dropped frame shifts the next
keyframe by one frame instead of losing it. Each keyframe takes every camera's image nearest in
time, and the lidar sweep nearest in time (when the reference is a camera), each within the
sensor's sync tolerance: ``sync_tolerance_s`` when given, else half that sensor's median frame
interval (half the keyframe period for a sensor with one frame). A keyframe for which a sensor has
no frame within its tolerance, or which needs a pose outside ``poses.csv``'s time span, is
dropped; one warning per log names the sensor and how many were dropped.

Every image and sweep gets ``world_SE3_ego`` at its own timestamp, interpolated in SE(3) between
the recorded poses (:func:`~queryocc_pl.geometry.pose_interpolation.interpolate_poses`); the
keyframe's reference pose is the one at the reference time. A distorted camera is recorded with
the intrinsics of its undistorted image (:class:`~queryocc_pl.geometry.undistortion.CameraLens`:
the same ``K``), and its lens is kept here for the dataset to undistort with.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np

from queryocc_pl.data.camera_info import CameraInfo
from queryocc_pl.data.rig_log_files import (
    IMAGE_SUFFIXES,
    LIDAR_SUFFIX,
    RigCalibration,
    RigLogFileError,
    check_image_size,
    read_poses_csv,
    read_rig_yaml,
    sensor_files,
)
from queryocc_pl.data.sequences import step_in_sequence
from queryocc_pl.errors import ConfigError, InputFileMissingError
from queryocc_pl.geometry.pose_interpolation import interpolate_poses
from queryocc_pl.geometry.undistortion import CameraLens

log = logging.getLogger(__name__)

LIDAR: Final[str] = "lidar"
LOGS_FOLDER: Final[str] = "logs"


@dataclass(frozen=True)
class RigKeyframe:
    """One keyframe of a rig log.

    Attributes:
        token: ``<log_id>/<timestamp_ns>``.
        log_id: the log.
        index_in_log: position among the log's keyframes.
        timestamp_ns: the reference frame's time (t0 of a sample built on this keyframe).
        world_SE3_ego: ``(4, 4)`` float64 ego pose at ``timestamp_ns``.
        cameras: per camera of ``rig.yaml`` (its order), the image with its pinhole intrinsics
            and the ego pose at the image's time (``timestamp_us``).
        lidar_filename: the sweep relative to the root, or None (no lidar in the log).
        lidar_timestamp_ns: the sweep's time (0 without lidar).
        lidar_world_SE3_ego: ``(4, 4)`` ego pose at the sweep time, or None.
    """

    token: str
    log_id: str
    index_in_log: int
    timestamp_ns: int
    world_SE3_ego: np.ndarray
    cameras: tuple[CameraInfo, ...]
    lidar_filename: str | None = None
    lidar_timestamp_ns: int = 0
    lidar_world_SE3_ego: np.ndarray | None = None

    @property
    def timestamp_us(self) -> int:
        return self.timestamp_ns // 1000


@dataclass
class RigLogIndex:
    """Keyframes of a set of rig logs, grouped by log in time order, and each log's lidar
    extrinsics and camera lenses."""

    root: str
    keyframes: list[RigKeyframe] = field(default_factory=list)
    logs: dict[str, list[int]] = field(default_factory=dict)  # log id -> keyframe indices
    #: log id -> (4, 4) ego_SE3_lidar (logs with lidar only)
    ego_SE3_lidar: dict[str, np.ndarray] = field(default_factory=dict)
    #: log id -> camera name -> lens (the dataset undistorts with it)
    lenses: dict[str, dict[str, CameraLens]] = field(default_factory=dict)

    def neighbour(self, index: int, offset: int) -> int | None:
        """Index of the keyframe ``offset`` keyframes away in the same log, or None."""
        info = self.keyframes[index]
        return step_in_sequence(self.logs[info.log_id], info.index_in_log, offset)

    def lens(self, cam: CameraInfo) -> CameraLens:
        """The lens of a keyframe's camera (its file is ``logs/<log_id>/cameras/<name>/...``)."""
        log_id = Path(cam.filename).parts[1]
        return self.lenses[log_id][cam.channel]


def list_logs(root: Path) -> list[str]:
    """The log ids (folders of ``<root>/logs``), sorted.

    Raises:
        InputFileMissingError: no ``logs/`` folder, or no log in it.
    """
    folder = root / LOGS_FOLDER
    if not folder.is_dir():
        state = "exists" if root.is_dir() else "does not exist"
        raise InputFileMissingError(
            f"rig-log folder not found: {folder} (root {state}); expected ROOT/logs/<log_id>/"
        )
    ids = sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not ids:
        raise InputFileMissingError(f"{folder}: no log folder")
    return ids


def select_keyframes(reference_ns: np.ndarray, keyframe_hz: float) -> np.ndarray:
    """Indices of the reference frames that are keyframes (module docstring: the first, then
    each first frame at least ``1 / keyframe_hz`` minus half a median frame interval after the
    previous keyframe)."""
    if len(reference_ns) < 2:
        return np.arange(len(reference_ns))
    period_ns = 1e9 / keyframe_hz
    half_frame_ns = 0.5 * float(np.median(np.diff(reference_ns)))
    chosen = [0]
    for i in range(1, len(reference_ns)):
        if reference_ns[i] - reference_ns[chosen[-1]] >= period_ns - half_frame_ns:
            chosen.append(i)
    return np.asarray(chosen, dtype=np.int64)


def default_tolerance_ns(times_ns: np.ndarray, keyframe_hz: float) -> float:
    """Half the median frame interval of a sensor (half a keyframe period with one frame)."""
    if len(times_ns) < 2:
        return 0.5e9 / keyframe_hz
    return 0.5 * float(np.median(np.diff(times_ns)))


def nearest_frames(
    times_ns: np.ndarray, query_ns: np.ndarray, tolerance_ns: float
) -> tuple[np.ndarray, np.ndarray]:
    """For each query the index of the nearest frame and whether it lies within the tolerance."""
    right = np.clip(np.searchsorted(times_ns, query_ns), 1, max(1, len(times_ns) - 1))
    left = right - 1
    if len(times_ns) == 1:
        nearest = np.zeros(len(query_ns), dtype=np.int64)
    else:
        closer_left = np.abs(query_ns - times_ns[left]) <= np.abs(times_ns[right] - query_ns)
        nearest = np.where(closer_left, left, right)
    return nearest, np.abs(times_ns[nearest] - query_ns) <= tolerance_ns


@dataclass(frozen=True)
class KeyframeRules:
    """How keyframes are made (the datamodule's arguments).

    Attributes:
        keyframe_hz: keyframe rate.
        reference: the camera name or ``"lidar"`` whose clock makes keyframes (None: the lidar
            when the log has sweeps, else the first camera).
        sync_tolerance_s: largest time between a keyframe and a sensor's frame (None: half the
            sensor's median frame interval).
        require_lidar: keyframes need a lidar sweep (the supervision reads lidar).
    """

    keyframe_hz: float = 2.0
    reference: str | None = None
    sync_tolerance_s: float | None = None
    require_lidar: bool = True

    def __post_init__(self) -> None:
        if not self.keyframe_hz > 0:
            raise ConfigError(f"data.init_args.keyframe_hz must be > 0, got {self.keyframe_hz}")
        if self.sync_tolerance_s is not None and not self.sync_tolerance_s >= 0:
            raise ConfigError(
                f"data.init_args.sync_tolerance_s must be >= 0 or null, got {self.sync_tolerance_s}"
            )

    def tolerance_ns(self, times_ns: np.ndarray) -> float:
        if self.sync_tolerance_s is not None:
            return self.sync_tolerance_s * 1e9
        return default_tolerance_ns(times_ns, self.keyframe_hz)


class _LogReader:
    """One log's files and the keyframes made from them (one use, by :func:`build_rig_log_index`)."""

    def __init__(self, root: Path, log_id: str, rules: KeyframeRules) -> None:
        self.root, self.log_id, self.rules = root, log_id, rules
        self.folder = root / LOGS_FOLDER / log_id
        self.rig_path = self.folder / "rig.yaml"
        self.rig: RigCalibration = read_rig_yaml(self.rig_path)
        self.pose_path = self.folder / "poses.csv"
        self.pose_ns, self.poses = read_poses_csv(self.pose_path)
        self.images: dict[str, tuple[np.ndarray, list[str]]] = {}
        for cam in self.rig.cameras:
            folder = self.folder / "cameras" / cam.name
            if not folder.is_dir():
                raise InputFileMissingError(
                    f"{folder}: missing; {self.rig_path} lists camera {cam.name!r}"
                )
            self.images[cam.name] = sensor_files(folder, IMAGE_SUFFIXES)
            check_image_size(folder / self.images[cam.name][1][0], cam, self.rig_path)
        self.sweeps = self._sweeps()

    def _sweeps(self) -> tuple[np.ndarray, list[str]] | None:
        folder = self.folder / LIDAR
        has_sweeps = folder.is_dir() and any(folder.glob(f"*{LIDAR_SUFFIX}"))
        if has_sweeps and self.rig.ego_SE3_lidar is None:
            raise RigLogFileError(
                f"{self.rig_path}: {folder} holds sweeps but there is no 'lidar' section "
                "(lidar: {ego_SE3_lidar: {translation_m: [...], rotation_wxyz: [...]}})"
            )
        if not has_sweeps:
            if self.rules.require_lidar or self.rules.reference == LIDAR:
                raise InputFileMissingError(
                    f"{folder}: no <timestamp_ns>.npy lidar sweep, but "
                    + (
                        "reference: lidar makes the keyframes"
                        if self.rules.reference == LIDAR
                        else "the supervision reads lidar (supervision.source lidar or both)"
                    )
                )
            return None
        return sensor_files(folder, (LIDAR_SUFFIX,))

    def reference(self) -> str:
        """The sensor whose clock makes this log's keyframes."""
        name = self.rules.reference
        if name is None:
            return LIDAR if self.sweeps is not None else self.rig.cameras[0].name
        if name != LIDAR and name not in self.images:
            raise ConfigError(
                f"data.init_args.reference={name!r} is not a camera of {self.rig_path} "
                f"({self.rig.camera_names()}) nor 'lidar'"
            )
        return name

    def keyframes(self) -> list[RigKeyframe]:
        """The log's keyframes; logs one warning with the count of dropped keyframes per
        reason. The lidar takes part when it is the reference or the supervision reads it."""
        reference = self.reference()
        sensors = dict(self.images)
        if self.sweeps is not None and (self.rules.require_lidar or reference == LIDAR):
            sensors[LIDAR] = self.sweeps
        ref_ns = sensors[reference][0]
        key_ns = ref_ns[select_keyframes(ref_ns, self.rules.keyframe_hz)]
        keep = np.ones(len(key_ns), dtype=bool)
        dropped: dict[str, int] = {}
        chosen: dict[str, np.ndarray] = {}
        for name, (times, _) in sensors.items():
            if name == reference:
                chosen[name] = np.searchsorted(times, key_ns)
                continue
            tolerance_ns = self.rules.tolerance_ns(times)
            nearest, within = nearest_frames(times, key_ns, tolerance_ns)
            missing = "no lidar sweep" if name == LIDAR else f"no image of {name!r}"
            reason = f"{missing} within {tolerance_ns / 1e6:.1f} ms"
            dropped[reason] = int((keep & ~within).sum())
            keep &= within
            chosen[name] = nearest
        sensor_ns = np.stack([key_ns] + [sensors[n][0][chosen[n]] for n in sensors], axis=1)
        in_span = ((sensor_ns >= self.pose_ns[0]) & (sensor_ns <= self.pose_ns[-1])).all(axis=1)
        dropped[f"a time outside {self.pose_path.name}'s span"] = int((keep & ~in_span).sum())
        keep &= in_span
        counts = {k: v for k, v in dropped.items() if v}
        if counts:
            log.warning(
                "rig log %s: %d of %d keyframe(s) dropped: %s",
                self.log_id,
                int((~keep).sum()),
                len(key_ns),
                "; ".join(f"{reason} ({n})" for reason, n in counts.items()),
            )
        rows = np.flatnonzero(keep)
        poses = interpolate_poses(self.pose_ns, self.poses, sensor_ns[rows], str(self.pose_path))
        out = []
        for k, row in enumerate(rows):
            out.append(
                self._keyframe(k, int(key_ns[row]), poses[k], int(row), chosen, list(sensors))
            )
        return out

    def _keyframe(
        self,
        k: int,
        key_ns: int,
        poses: np.ndarray,
        row: int,
        chosen: dict[str, np.ndarray],
        order: list[str],
    ) -> RigKeyframe:
        """Keyframe ``k`` of the log from its sensors' frames (``order``: pose column 1 + i is
        sensor ``order[i]``, column 0 the keyframe time)."""
        logs = Path(LOGS_FOLDER) / self.log_id
        cams = []
        for cam in self.rig.cameras:
            times, names = self.images[cam.name]
            frame = int(chosen[cam.name][row])
            filename = (logs / "cameras" / cam.name / names[frame]).as_posix()
            what = f"rig log {self.log_id} camera {cam.name!r} image {names[frame]}"
            info = CameraInfo(
                channel=cam.name,
                filename=filename,
                timestamp_us=int(times[frame]) // 1000,
                intrinsics=cam.lens.pinhole_intrinsics,
                width_px=cam.lens.width_px,
                height_px=cam.lens.height_px,
                ego_SE3_cam=cam.ego_SE3_cam,
                world_SE3_ego=poses[1 + order.index(cam.name)],
            )
            cams.append(info.validated(what))
        lidar: dict = {}
        if LIDAR in chosen and self.sweeps is not None:
            times, names = self.sweeps
            frame = int(chosen[LIDAR][row])
            lidar = {
                "lidar_filename": (logs / LIDAR / names[frame]).as_posix(),
                "lidar_timestamp_ns": int(times[frame]),
                "lidar_world_SE3_ego": poses[1 + order.index(LIDAR)],
            }
        return RigKeyframe(
            token=f"{self.log_id}/{int(key_ns)}",
            log_id=self.log_id,
            index_in_log=k,
            timestamp_ns=int(key_ns),
            world_SE3_ego=poses[0],
            cameras=tuple(cams),
            **lidar,
        )


def build_rig_log_index(
    root: str | Path, log_ids: list[str] | None, rules: KeyframeRules
) -> RigLogIndex:
    """Index the keyframes of the logs ``log_ids`` (default every log) of ``<root>/logs``.

    Raises:
        InputFileMissingError: no ``logs/`` folder, a listed log, its ``rig.yaml``,
            ``poses.csv`` or a camera folder missing, or lidar needed and absent.
        RigLogFileError: a file that does not follow the format (named, with what was expected).
        ConfigError: an unknown ``reference``, a bad rate or tolerance.
    """
    root = Path(root)
    available = list_logs(root)
    log_ids = available if log_ids is None else log_ids
    missing = sorted(set(log_ids) - set(available))
    if missing:
        raise InputFileMissingError(
            f"{len(missing)} log(s) are not folders of {root / LOGS_FOLDER}: {missing[:5]}"
            f"{' ...' if len(missing) > 5 else ''} (found {available[:5]}"
            f"{' ...' if len(available) > 5 else ''})"
        )
    index = RigLogIndex(root=str(root))
    for log_id in log_ids:
        reader = _LogReader(root, log_id, rules)
        keyframes = reader.keyframes()
        index.logs[log_id] = list(
            range(len(index.keyframes), len(index.keyframes) + len(keyframes))
        )
        index.keyframes.extend(keyframes)
        index.lenses[log_id] = {c.name: c.lens for c in reader.rig.cameras}
        if reader.rig.ego_SE3_lidar is not None:
            index.ego_SE3_lidar[log_id] = reader.rig.ego_SE3_lidar
    return index
