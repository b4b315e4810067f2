"""Export simtown scenes in the Argoverse 2 Sensor layout, loadable by ``AV2DataModule`` unchanged.

Layout written (the AV2 Sensor release; column names and dtypes as the real feathers)::

    <out>/<split>/<log_id>/calibration/intrinsics.feather          sensor_name str, fx_px fy_px
        cx_px cy_px k1 k2 k3 float64, height_px width_px uint16
    <out>/<split>/<log_id>/calibration/egovehicle_SE3_sensor.feather  sensor_name str,
        qw qx qy qz tx_m ty_m tz_m float64
    <out>/<split>/<log_id>/city_SE3_egovehicle.feather             timestamp_ns int64, qw..tz_m
    <out>/<split>/<log_id>/sensors/lidar/<timestamp_ns>.feather    x y z float16 (ego frame),
        intensity uint8, laser_number uint8, offset_ns int32
    <out>/<split>/<log_id>/sensors/cameras/<ring camera>/<timestamp_ns>.jpg
    <out>/SIMTOWN.json                                              written last (see export_common)

The rig: SOURCE for every number below is the real calibration of AV2 log
``7fab2350-7eaf-3b7e-a39d-6937a4c1bede`` (``tests/data/av2-sensor``, from argoverse/av2-api's
test data): the 7 ring cameras (``ring_front_center`` portrait 1550x2048, the others
2048x1550) and the two roof VLP-32C (``up_lidar`` upright, ``down_lidar`` mounted upside down).
Distortion is written as zero because the renderer draws ideal pinhole images. The stereo pair
is left out (the loaders use the ring only). Beams: see ``VLP32_ELEVATIONS_DEG``.

Timing: sweeps at ``sweeps_per_keyframe`` per 0.5 s (default 5 = AV2's 10 Hz, so the loader's
default ``keyframe_hz=2`` finds the simtown keyframes). Images are rendered at keyframe sweeps only
(AV2's 20 Hz images between keyframes are never read by a keyframe loader), each camera a few
milliseconds after its sweep, inside AV2's 16.7 ms synchronisation window. A sweep merges both
lidars in the ego frame at the sweep time; ``laser_number`` is the beam (0-31 ``up_lidar``,
32-63 ``down_lidar``, ascending elevation), which is how the loader tells the two apart.
Ego poses are written at every sweep and image time.

Each log is written under ``<out>/.partial/`` and moved into its split when complete, so a rerun
redoes only unfinished logs.
"""

from __future__ import annotations

import shutil
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather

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
)
from simtown.nuscenes_writer import matrix_to_quaternion_wxyz, write_jpeg
from simtown.rig import CameraCalibration, LidarCalibration

FORMAT: Final[str] = "av2"
DATASET_NAME: Final[str] = "simtown-av2"
AV2_LIDAR_HZ: Final[float] = 10.0
DEFAULT_SWEEPS_PER_KEYFRAME: Final[int] = 5  # 10 Hz sweeps, 2 Hz keyframes
LASERS_PER_LIDAR: Final[int] = 32
LANDSCAPE_PX: Final[tuple[int, int]] = (2048, 1550)  # (width, height) of the calibration
PORTRAIT_PX: Final[tuple[int, int]] = (1550, 2048)

# sensor -> (translation_m, rotation_wxyz) of egovehicle_SE3_sensor; (fx, fy, cx, cy) at full size.
_RING: Final[dict[str, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]]] = {
    "ring_front_center": (
        (1.6350176513238963, 0.0026764466473251165, 1.3979667966613305),
        (0.5016454083000883, -0.49861992463738697, 0.5010700093854159, -0.4986570973931321),
        (1776.0414843455, 1776.0414843455, 777.9905731522801, 1013.5243245107571),
    ),
    "ring_front_right": (
        (1.551259573878562, -0.19923044066844628, 1.3979179552059033),
        (0.26402932593622547, -0.27728561086787995, 0.6702610722695515, -0.6357289517171294),
        (1685.8840901891408, 1685.8840901891408, 1028.006768314823, 766.1582232250313),
    ),
    "ring_side_right": (
        (1.305500263356305, -0.27879623228142614, 1.3959945222788004),
        (-0.05608575951139094, 0.05360200623431903, 0.723359075890559, -0.6860997448144425),
        (1686.7638467077434, 1686.7638467077434, 1028.958595729471, 764.8482765186745),
    ),
    "ring_rear_right": (
        (1.1005214781887618, -0.12716800711051623, 1.4150086218824551),
        (-0.3683557087809761, 0.3682228463383792, 0.603709017425702, -0.6035407438788373),
        (1689.2447690376894, 1689.2447690376894, 1027.0117714777393, 770.8190672087724),
    ),
    "ring_rear_left": (
        (1.0901927612282827, 0.1261058854317256, 1.4187160692640517),
        (0.6018894923037899, -0.603460038324157, -0.36995572147209965, 0.36972663597602884),
        (1683.9427194028247, 1683.9427194028247, 1029.0437286531248, 765.7692585224911),
    ),
    "ring_side_left": (
        (1.3055450433034086, 0.27568346854280557, 1.4074489240480248),
        (0.6877336618462229, -0.7214795406285526, -0.059285282990470756, 0.05454299257226344),
        (1688.195048553132, 1688.195048553132, 1027.7157091799895, 765.5452203336209),
    ),
    "ring_front_left": (
        (1.5457804598205394, 0.20369812501815315, 1.3942547233614708),
        (0.6370443421179737, -0.668888208122973, 0.276861731156097, -0.2647841631041512),
        (1687.5277831424328, 1687.5277831424328, 1031.4437114166703, 768.2538486428283),
    ),
}
_LIDARS: Final[dict[str, tuple[tuple[float, ...], tuple[float, ...]]]] = {
    "up_lidar": ((1.35018, 0.0, 1.64042), (0.9999870714742982, 0.0, 0.0, -0.005084966495157445)),
    "down_lidar": (
        (1.3467614766959441, 0.0045669612308231996, 1.5254961741451358),
        (-0.0005378898980682196, -0.9949195814043752, 0.10067133271798985, -0.0001413555239330126),
    ),
}
#: Capture time of each ring camera after its sweep (plausible: well inside the 16.7 ms window).
CAMERA_OFFSETS_US: Final[tuple[int, ...]] = (2000, 3000, 4000, 5000, 6000, 7000, 8000)


@dataclass(frozen=True)
class AV2Rig:
    """The 7 ring cameras (in ``AV2_RING_CAMERAS`` order) and the two lidars (up, down)."""

    cameras: tuple[CameraCalibration, ...]
    lidars: tuple[LidarCalibration, LidarCalibration]


def make_av2_rig(config: SimConfig) -> AV2Rig:
    """The AV2 rig at the simtown render width (``config.image_width`` = long image side).

    Landscape cameras render at ``W x round(W * 1550 / 2048)``, the portrait front camera at the
    transposed size, keeping AV2's 4:3 aspect whatever the nuScenes-style ``--image-size``.
    """
    long_px = config.image_width
    short_px = max(1, round(long_px * LANDSCAPE_PX[1] / LANDSCAPE_PX[0]))
    cameras = []
    for c, (name, (translation, rotation, pinhole)) in enumerate(_RING.items()):
        portrait = name == "ring_front_center"
        cameras.append(
            scaled_camera(
                name,
                translation,  # type: ignore[arg-type]
                rotation,  # type: ignore[arg-type]
                pinhole,  # type: ignore[arg-type]
                PORTRAIT_PX if portrait else LANDSCAPE_PX,
                (short_px, long_px) if portrait else (long_px, short_px),
                CAMERA_OFFSETS_US[c],
            )
        )
    up, down = (
        lidar_calibration(t, q, config)  # type: ignore[arg-type]
        for t, q in _LIDARS.values()
    )
    return AV2Rig(cameras=tuple(cameras), lidars=(up, down))


def av2_log_id(config: SimConfig, scene_index: int) -> str:
    """A deterministic UUID4-shaped log id (AV2 log ids are UUIDs)."""
    return str(uuid.UUID(bytes=stable_bytes(16, config.seed, scene_index, "av2-log"), version=4))


# ---------------------------------------------------------------------- feather writers
def _write_feather(path: Path, table: pa.Table) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    feather.write_feather(table, path)


def _pose_columns(poses: list[np.ndarray]) -> dict[str, np.ndarray]:
    quats = np.array([matrix_to_quaternion_wxyz(p[:3, :3]) for p in poses], dtype=np.float64)
    trans = np.array([p[:3, 3] for p in poses], dtype=np.float64)
    return {
        "qw": quats[:, 0],
        "qx": quats[:, 1],
        "qy": quats[:, 2],
        "qz": quats[:, 3],
        "tx_m": trans[:, 0],
        "ty_m": trans[:, 1],
        "tz_m": trans[:, 2],
    }


def write_calibration(log_dir: Path, rig: AV2Rig) -> None:
    """``calibration/intrinsics.feather`` and ``calibration/egovehicle_SE3_sensor.feather``."""
    cams = rig.cameras
    names = [c.channel for c in cams] + list(_LIDARS)
    extrinsics = [c.ego_SE3_cam for c in cams] + [lidar.ego_SE3_lidar for lidar in rig.lidars]
    _write_feather(
        log_dir / "calibration" / "egovehicle_SE3_sensor.feather",
        pa.table({"sensor_name": pa.array(names, pa.string()), **_pose_columns(extrinsics)}),
    )
    k = np.stack([c.intrinsics for c in cams])
    zeros = np.zeros(len(cams))
    intrinsics = pa.table(
        {
            "sensor_name": pa.array([c.channel for c in cams], pa.string()),
            "fx_px": k[:, 0, 0],
            "fy_px": k[:, 1, 1],
            "cx_px": k[:, 0, 2],
            "cy_px": k[:, 1, 2],
            "k1": zeros,
            "k2": zeros,
            "k3": zeros,
            "height_px": np.array([c.height_px for c in cams], dtype=np.uint16),
            "width_px": np.array([c.width_px for c in cams], dtype=np.uint16),
        }
    )
    _write_feather(log_dir / "calibration" / "intrinsics.feather", intrinsics)


def write_city_poses(log_dir: Path, times_ns: list[int], poses: list[np.ndarray]) -> None:
    """``city_SE3_egovehicle.feather``, sorted by time."""
    order = np.argsort(np.asarray(times_ns, dtype=np.int64), kind="stable")
    table = pa.table(
        {
            "timestamp_ns": np.asarray(times_ns, dtype=np.int64)[order],
            **{k: v[order] for k, v in _pose_columns(poses).items()},
        }
    )
    _write_feather(log_dir / "city_SE3_egovehicle.feather", table)


def merged_sweep(scene: ExportScene, rig: AV2Rig, t_us: int) -> pa.Table:
    """Both lidars at ``t_us``, in the ego frame, as an AV2 sweep table.

    Returns:
        A table of ``p`` rows: x y z float16 (metres, ego frame at the sweep time), intensity
        uint8, laser_number uint8 (``32 * lidar + beam``), offset_ns int32 (0: the renderer's
        sweep is instantaneous).
    """
    xyz, intensity, laser = [], [], []
    for lidar_id, lidar in enumerate(rig.lidars):
        sweep = scene.render_lidar(lidar, t_us)
        points = sweep.points
        ego = lidar.ego_SE3_lidar
        xyz.append(points[:, :3].astype(np.float64) @ ego[:3, :3].T + ego[:3, 3])
        intensity.append(points[:, 3])
        laser.append(points[:, 4] + LASERS_PER_LIDAR * lidar_id)
    points_ego = np.concatenate(xyz)
    return pa.table(
        {
            "x": pa.array(points_ego[:, 0].astype(np.float16)),
            "y": pa.array(points_ego[:, 1].astype(np.float16)),
            "z": pa.array(points_ego[:, 2].astype(np.float16)),
            "intensity": pa.array(np.concatenate(intensity).astype(np.uint8)),
            "laser_number": pa.array(np.concatenate(laser).astype(np.uint8)),
            "offset_ns": pa.array(np.zeros(len(points_ego), dtype=np.int32)),
        }
    )


# ---------------------------------------------------------------------- one log, the dataset
def export_av2_log(
    scene: ExportScene,
    config: SimConfig,
    rig: AV2Rig,
    log_dir: Path,
    sweeps_per_keyframe: int,
    cache: PseudoLabelCache | None = None,
    rel_prefix: str = "",
) -> int:
    """Write one scene as the AV2 log folder ``log_dir``; returns the images written.

    ``rel_prefix`` (``<split>/<log_id>``) makes the pseudo-label keys the image paths relative to
    the dataset root, as the loader looks them up.
    """
    times_ns: list[int] = []
    poses: list[np.ndarray] = []
    write_calibration(log_dir, rig)
    sweeps = sweep_times_us(scene, config.frames, sweeps_per_keyframe)
    n_images = 0
    for j, t_us in enumerate(sweeps):
        _write_feather(
            log_dir / "sensors" / "lidar" / f"{t_us * 1000}.feather",
            merged_sweep(scene, rig, t_us),
        )
        times_ns.append(t_us * 1000)
        poses.append(scene.global_SE3_ego(t_us))
        if j % sweeps_per_keyframe:
            continue  # images only at keyframes
        for cam in rig.cameras:
            cam_us = t_us + cam.time_offset_us
            image = scene.render_camera(cam, cam_us)
            rel = f"sensors/cameras/{cam.channel}/{cam_us * 1000}.jpg"
            write_jpeg(log_dir / rel, image.rgb)
            if cache is not None:
                write_pseudolabels(cache, f"{rel_prefix}/{rel}", image, config.sky_depth_m)
            times_ns.append(cam_us * 1000)
            poses.append(scene.global_SE3_ego(cam_us))
            n_images += 1
    write_city_poses(log_dir, times_ns, poses)
    return n_images


def export_av2(
    config: SimConfig,
    out: Path,
    sweeps_per_keyframe: int = DEFAULT_SWEEPS_PER_KEYFRAME,
    pseudolabels: bool = False,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Write every scene of ``config`` as an AV2 log in ``out/<train|val>/``.

    Args:
        config: the simtown parameters (the same as for the nuScenes output of these scenes).
        out: dataset root (the ``AV2DataModule`` ``root``).
        sweeps_per_keyframe: lidar sweeps per 0.5 s keyframe period (5 = AV2's 10 Hz; with 1,
            load with ``keyframe_hz=10`` so that every sweep is a keyframe).
        pseudolabels: also write the renderer's depth and semantics as a pseudo-label cache in
            ``out/pseudolabels`` (the paper mixes AV2 with lidar supervision only, so off).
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
    rig = make_av2_rig(config)
    cache = PseudoLabelCache(out / "pseudolabels", DATASET_NAME) if pseudolabels else None
    n_images = 0
    for index in range(config.scenes):
        scene = load_scene(config, index)
        log_id = av2_log_id(config, index)
        final = out / scene.split / log_id
        if not final.is_dir():
            partial = out / ".partial" / log_id
            shutil.rmtree(partial, ignore_errors=True)
            export_av2_log(
                scene, config, rig, partial, sweeps_per_keyframe, cache, f"{scene.split}/{log_id}"
            )
            final.parent.mkdir(parents=True, exist_ok=True)
            partial.rename(final)
        n_images += config.frames * len(rig.cameras)
        if progress is not None:
            progress(1)
    shutil.rmtree(out / ".partial", ignore_errors=True)
    if cache is not None:
        cache.record("depth", "simtown-renderer (z-depth, m)", {"seed": config.seed}, n_images)
        cache.record("semantics", "simtown-renderer (trained ids)", {"seed": config.seed}, n_images)
    finish_export(out, parameters)
    return out
