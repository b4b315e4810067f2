"""Export simtown scenes in the nuPlan layout, loadable by ``NuPlanDataModule`` unchanged.

Layout written (the nuPlan release)::

    <out>/splits/trainval/<log>.db     train scenes (one SQLite log database per scene)
    <out>/splits/test/<log>.db         val scenes (nuPlan keeps held-out logs under test)
    <out>/sensor_blobs/<log>/CAM_F0/<image token>.jpg  ... 8 channels CAM_F0..CAM_B0..CAM_L0
    <out>/sensor_blobs/<log>/MergedPointCloud/<lidar_pc token>.pcd
    <out>/SIMTOWN.json                 written last (see export_common)

The database has the tables and columns of nuplan-devkit's ORM (``nuplan/database/nuplan_db_orm``)
that a sensor loader reads — ``log``, ``ego_pose``, ``camera``, ``image``, ``lidar``,
``lidar_pc``, ``scene`` — with 8-byte BLOB tokens, integer microsecond timestamps and pickled
numpy ``translation`` / ``rotation`` (wxyz) / ``intrinsic`` / ``distortion`` columns; the
annotation tables (``lidar_box``, ``track``, ``scenario_tag``, ...) are not written.

The rig (plausible, not a measured calibration): 8 cameras of 1920x1080 with the pinhole of
nuPlan's cameras (``fx = fy = 1545 px``, principal point ``(960, 560)``, ~64 deg horizontal field
of view, as the project's nuPlan fixture), looking every 45 deg around the car (F0 ahead, L0/L1/L2
to the left and front-to-back, B0 behind, R0/R1/R2 to the right), level, on a roof ring 1.6 m up;
rendered at ``config.image_width`` wide, 16:9. Distortion is written as zeros (the renderer draws
ideal pinhole images). The merged point cloud comes from one roof lidar 1.9 m up with identity
rotation, 32 beams in [-25, +15] deg: nuPlan merges five lidars into the ``MergedPointCloud``
frame, and the loader starts every ray at that frame's origin, so one lidar is what it models.

Timing: ``lidar_pc`` rows at ``sweeps_per_keyframe`` per 0.5 s (default 10 = nuPlan's 20 Hz);
images only at keyframes, a few ms after the sweep (nuPlan's 10 Hz cameras are matched within
50 ms). Each image and point cloud has its own ``ego_pose`` row at its capture time.

Blobs are written first and the database last (to a temporary name, then renamed), so a log is
complete exactly when its ``.db`` exists and a rerun redoes only unfinished logs.
"""

from __future__ import annotations

import pickle
import sqlite3
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from queryocc_pl.atomic_io import atomic_path, atomic_write_bytes
from queryocc_pl.pseudolabels import PseudoLabelCache
from simtown.config import SimConfig
from simtown.export_common import (
    ExportScene,
    export_parameters,
    export_status,
    finish_export,
    lidar_calibration,
    load_scene,
    scaled_camera,
    stable_bytes,
    sweep_times_us,
    write_pseudolabels,
    yaw_camera_rotation_wxyz,
)
from simtown.nuscenes_writer import matrix_to_quaternion_wxyz, write_jpeg
from simtown.rig import CameraCalibration, LidarCalibration

FORMAT: Final[str] = "nuplan"
DATASET_NAME: Final[str] = "simtown-nuplan"
DEFAULT_SWEEPS_PER_KEYFRAME: Final[int] = 10  # 20 Hz lidar_pc, 2 Hz keyframes
SPLIT_DIRS: Final[dict[str, str]] = {"train": "splits/trainval", "val": "splits/test"}
MERGED_LIDAR: Final[str] = "MergedPointCloud"
FULL_SIZE_PX: Final[tuple[int, int]] = (1920, 1080)
PINHOLE_PX: Final[tuple[float, float, float, float]] = (1545.0, 1545.0, 960.0, 560.0)
CAMERA_HEIGHT_M: Final[float] = 1.6
LIDAR_TRANSLATION_M: Final[tuple[float, float, float]] = (1.3, 0.0, 1.9)
EPSG_UTM: Final[int] = 32611  # nuPlan Las Vegas logs' UTM zone, written as in real rows
#: channel -> yaw in degrees (ego x forward, y left), in ``NUPLAN_CAMERAS`` order.
CAMERA_YAW_DEG: Final[dict[str, float]] = {
    "CAM_F0": 0.0,
    "CAM_R0": -45.0,
    "CAM_R1": -90.0,
    "CAM_R2": -135.0,
    "CAM_B0": 180.0,
    "CAM_L2": 135.0,
    "CAM_L1": 90.0,
    "CAM_L0": 45.0,
}
CAMERA_OFFSETS_US: Final[tuple[int, ...]] = (5000, 5500, 6000, 6500, 7000, 7500, 8000, 8500)

#: The ORM tables a sensor loader reads (nuplan-devkit ``nuplan_db_orm``), as SQLite DDL.
NUPLAN_SCHEMA: Final[str] = """
CREATE TABLE log (token BLOB(8) PRIMARY KEY, vehicle_name VARCHAR(64), date VARCHAR(64),
    timestamp INTEGER, logfile VARCHAR(64), location VARCHAR(64), map_version VARCHAR(64));
CREATE TABLE ego_pose (token BLOB(8) PRIMARY KEY, timestamp INTEGER, x FLOAT, y FLOAT, z FLOAT,
    qw FLOAT, qx FLOAT, qy FLOAT, qz FLOAT, vx FLOAT, vy FLOAT, vz FLOAT, acceleration_x FLOAT,
    acceleration_y FLOAT, acceleration_z FLOAT, angular_rate_x FLOAT, angular_rate_y FLOAT,
    angular_rate_z FLOAT, epsg INTEGER, log_token BLOB(8) NOT NULL REFERENCES log(token));
CREATE TABLE camera (token BLOB(8) PRIMARY KEY, log_token BLOB(8) NOT NULL REFERENCES log(token),
    channel VARCHAR(64), model VARCHAR(64), translation BLOB, rotation BLOB, intrinsic BLOB,
    distortion BLOB, width INTEGER, height INTEGER);
CREATE TABLE image (token BLOB(8) PRIMARY KEY, next_token BLOB(8) REFERENCES image(token),
    prev_token BLOB(8) REFERENCES image(token),
    ego_pose_token BLOB(8) NOT NULL REFERENCES ego_pose(token),
    camera_token BLOB(8) NOT NULL REFERENCES camera(token), filename_jpg VARCHAR(128),
    timestamp INTEGER);
CREATE TABLE lidar (token BLOB(8) PRIMARY KEY, log_token BLOB(8) NOT NULL REFERENCES log(token),
    channel VARCHAR(64), model VARCHAR(64), translation BLOB, rotation BLOB);
CREATE TABLE scene (token BLOB(8) PRIMARY KEY, log_token BLOB(8) NOT NULL REFERENCES log(token),
    name TEXT, goal_ego_pose_token BLOB(8) REFERENCES ego_pose(token), roadblock_ids TEXT);
CREATE TABLE lidar_pc (token BLOB(8) PRIMARY KEY, next_token BLOB(8) REFERENCES lidar_pc(token),
    prev_token BLOB(8) REFERENCES lidar_pc(token),
    ego_pose_token BLOB(8) NOT NULL REFERENCES ego_pose(token),
    lidar_token BLOB(8) NOT NULL REFERENCES lidar(token),
    scene_token BLOB(8) NOT NULL REFERENCES scene(token), filename VARCHAR(128),
    timestamp INTEGER);
"""
_PCD_FIELDS: Final[tuple[str, ...]] = ("x", "y", "z", "intensity", "ring", "lidar_info")


@dataclass(frozen=True)
class NuPlanRig:
    """The 8 cameras (in ``NUPLAN_CAMERAS`` order) and the merged-cloud lidar."""

    cameras: tuple[CameraCalibration, ...]
    lidar: LidarCalibration


def make_nuplan_rig(config: SimConfig) -> NuPlanRig:
    """The rig described in the module docstring, rendered ``W x round(W * 9 / 16)``."""
    width = config.image_width
    size = (width, max(1, round(width * FULL_SIZE_PX[1] / FULL_SIZE_PX[0])))
    cameras = []
    for c, (channel, yaw_deg) in enumerate(CAMERA_YAW_DEG.items()):
        yaw = np.radians(yaw_deg)
        # on an ellipse around the roof centre: 0.8 m to the front/back, 0.5 m to the sides
        translation = (1.0 + 0.8 * np.cos(yaw), 0.5 * np.sin(yaw), CAMERA_HEIGHT_M)
        cameras.append(
            scaled_camera(
                channel,
                tuple(float(v) for v in translation),  # type: ignore[arg-type]
                yaw_camera_rotation_wxyz(yaw_deg),  # type: ignore[arg-type]
                PINHOLE_PX,
                FULL_SIZE_PX,
                size,
                CAMERA_OFFSETS_US[c],
            )
        )
    lidar = lidar_calibration(LIDAR_TRANSLATION_M, (1.0, 0.0, 0.0, 0.0), config)
    return NuPlanRig(cameras=tuple(cameras), lidar=lidar)


def write_pcd(path: Path, points: np.ndarray) -> None:
    """Write ``(p, 5)`` x y z intensity ring as a binary PCD with nuPlan's six float fields."""
    cloud = np.zeros(len(points), dtype=np.dtype([(f, "<f4") for f in _PCD_FIELDS]))
    for i, name in enumerate(_PCD_FIELDS[:5]):
        cloud[name] = points[:, i]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(_PCD_FIELDS)}\nSIZE {' '.join('4' * len(_PCD_FIELDS))}\n"
        f"TYPE {' '.join('F' * len(_PCD_FIELDS))}\nCOUNT {' '.join('1' * len(_PCD_FIELDS))}\n"
        f"WIDTH {len(cloud)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(cloud)}\nDATA binary\n"
    )
    atomic_write_bytes(path, header.encode() + cloud.tobytes())


class _LogWriter:
    """Accumulates the rows of one log database."""

    def __init__(self, config: SimConfig, scene: ExportScene) -> None:
        self.seed = config.seed
        self.scene = scene
        self.log_token = self.token("log")
        self.rows: dict[str, list[tuple[Any, ...]]] = {
            t: [] for t in ("log", "ego_pose", "camera", "image", "lidar", "lidar_pc", "scene")
        }

    def token(self, *parts: object) -> bytes:
        return stable_bytes(8, self.seed, self.scene.index, *parts)

    def ego_pose(self, t_us: int, kind: str, i: int) -> bytes:
        """Add the ego pose at ``t_us`` (global frame); returns its token."""
        token = self.token("ego_pose", kind, i)
        pose = self.scene.global_SE3_ego(t_us)
        w, x, y, z = matrix_to_quaternion_wxyz(pose[:3, :3])
        speed = self.scene.world.ego_speed_mps
        self.rows["ego_pose"].append(
            (token, int(t_us), *map(float, pose[:3, 3]), w, x, y, z, speed, 0.0, 0.0)
            + (0.0,) * 6
            + (EPSG_UTM, self.log_token)
        )
        return token

    def write(self, path: Path) -> None:
        """Write the database to ``path`` atomically (temp file beside it, fsync, rename)."""
        with atomic_path(path, suffix=".partial") as tmp:
            con = sqlite3.connect(tmp)
            try:
                con.executescript(NUPLAN_SCHEMA)
                for table, rows in self.rows.items():
                    if rows:
                        marks = ",".join("?" * len(rows[0]))
                        con.executemany(f"INSERT INTO {table} VALUES ({marks})", rows)
                con.commit()
            finally:
                con.close()


def _chain(tokens: list[bytes]) -> list[tuple[bytes | None, bytes | None]]:
    """``(prev, next)`` token of each element of a time-ordered chain."""
    return [
        (tokens[i - 1] if i > 0 else None, tokens[i + 1] if i + 1 < len(tokens) else None)
        for i in range(len(tokens))
    ]


def export_nuplan_log(
    scene: ExportScene,
    config: SimConfig,
    rig: NuPlanRig,
    out: Path,
    sweeps_per_keyframe: int,
    cache: PseudoLabelCache | None = None,
) -> Path:
    """Write one scene as ``out/<split dir>/<log>.db`` and its ``sensor_blobs``; returns the DB."""
    log = scene.logfile
    blobs = out / "sensor_blobs"
    db = _LogWriter(config, scene)
    db.rows["log"].append(
        (db.log_token, "simtown-ego", "2023-11-14", scene.base_us, log, "simtown", "simtown")
    )
    scene_token = db.token("scene")
    db.rows["scene"].append((scene_token, db.log_token, scene.name, None, ""))
    lidar_token = db.token("lidar")
    lidar = rig.lidar
    db.rows["lidar"].append(
        (
            lidar_token,
            db.log_token,
            MERGED_LIDAR,
            "simtown-merged",
            pickle.dumps(np.asarray(lidar.translation_m, dtype=np.float64)),
            pickle.dumps(np.asarray(lidar.rotation_wxyz, dtype=np.float64)),
        )
    )
    sweeps = sweep_times_us(scene, config.frames, sweeps_per_keyframe)
    pc_tokens = [db.token("lidar_pc", j) for j in range(len(sweeps))]
    for j, (t_us, (prev, nxt)) in enumerate(zip(sweeps, _chain(pc_tokens), strict=True)):
        filename = f"{log}/{MERGED_LIDAR}/{pc_tokens[j].hex()}.pcd"
        write_pcd(blobs / filename, scene.render_lidar(lidar, t_us).points)
        pose = db.ego_pose(t_us, "lidar_pc", j)
        db.rows["lidar_pc"].append(
            (pc_tokens[j], nxt, prev, pose, lidar_token, scene_token, filename, int(t_us))
        )
    keyframes = sweeps[::sweeps_per_keyframe]
    for c, cam in enumerate(rig.cameras):
        cam_token = db.token("camera", cam.channel)
        db.rows["camera"].append(
            (
                cam_token,
                db.log_token,
                cam.channel,
                "simtown-pinhole",
                pickle.dumps(np.asarray(cam.translation_m, dtype=np.float64)),
                pickle.dumps(np.asarray(cam.rotation_wxyz, dtype=np.float64)),
                pickle.dumps(np.asarray(cam.intrinsics, dtype=np.float64)),
                pickle.dumps(np.zeros(5)),
                cam.width_px,
                cam.height_px,
            )
        )
        tokens = [db.token("image", cam.channel, k) for k in range(len(keyframes))]
        for k, (t_key, (prev, nxt)) in enumerate(zip(keyframes, _chain(tokens), strict=True)):
            cam_us = t_key + cam.time_offset_us
            filename = f"{log}/{cam.channel}/{tokens[k].hex()}.jpg"
            image = scene.render_camera(cam, cam_us)
            write_jpeg(blobs / filename, image.rgb)
            if cache is not None:
                write_pseudolabels(cache, filename, image, config.sky_depth_m)
            pose = db.ego_pose(cam_us, "image", c * len(keyframes) + k)
            db.rows["image"].append((tokens[k], nxt, prev, pose, cam_token, filename, int(cam_us)))
    path = out / SPLIT_DIRS[scene.split] / f"{log}.db"
    db.write(path)
    return path


def export_nuplan(
    config: SimConfig,
    out: Path,
    sweeps_per_keyframe: int = DEFAULT_SWEEPS_PER_KEYFRAME,
    pseudolabels: bool = False,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Write every scene of ``config`` as a nuPlan log under ``out``.

    Args:
        config: the simtown parameters (the same as for the nuScenes output of these scenes).
        out: the nuPlan root (the ``NuPlanDataModule`` ``root``).
        sweeps_per_keyframe: ``lidar_pc`` rows per 0.5 s (10 = nuPlan's 20 Hz; with 1, load
            with ``keyframe_hz=20`` so that every row is a keyframe).
        pseudolabels: also write the renderer's depth and semantics as a pseudo-label cache in
            ``out/pseudolabels`` keyed by ``filename_jpg`` (off: the paper uses lidar for nuPlan).
        progress: called with 1 after each scene.

    Returns:
        ``out``. A finished export with the same parameters is left as is.
    """
    out = Path(out)
    parameters = export_parameters(
        config, FORMAT, sweeps_per_keyframe=sweeps_per_keyframe, pseudolabels=pseudolabels
    )
    if export_status(out, parameters):
        return out
    rig = make_nuplan_rig(config)
    cache = PseudoLabelCache(out / "pseudolabels", DATASET_NAME) if pseudolabels else None
    for index in range(config.scenes):
        scene = load_scene(config, index)
        if not (out / SPLIT_DIRS[scene.split] / f"{scene.logfile}.db").is_file():
            export_nuplan_log(scene, config, rig, out, sweeps_per_keyframe, cache)
        if progress is not None:
            progress(1)
    if cache is not None:
        n_images = config.scenes * config.frames * len(rig.cameras)
        cache.record("depth", "simtown-renderer (z-depth, m)", {"seed": config.seed}, n_images)
        cache.record("semantics", "simtown-renderer (trained ids)", {"seed": config.seed}, n_images)
    finish_export(out, parameters)
    return out
