"""What the simtown exporters (AV2, nuPlan) share: the scene's world, clocks, rendering, manifests.

An export renders the *same* scenes as ``queryocc-sim``'s nuScenes output: scene ``i`` is the
world of ``generate_world(scene_rng(config, i, STREAM_WORLD), config.frames)``, placed in the
same global frame (``global_SE3_town``) on the same clock (``BASE_TIMESTAMP_US + i *
SCENE_SPACING_US``, keyframes every 0.5 s), so the three formats hold one drive seen by three
rigs. Only the sensors differ: each exporter builds its own rig from
:class:`~simtown.rig.CameraCalibration` / :class:`~simtown.rig.LidarCalibration`
and renders it with :mod:`simtown.camera_render` and :mod:`simtown.lidar_render`.

Completion: an export writes ``SIMTOWN.json`` (its parameters) last, atomically. A folder with a
matching ``SIMTOWN.json`` is complete; one with different parameters is an error rather than a
silent mix of two datasets (as the nuScenes writer's scene fragments).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from queryocc_pl.pseudolabels import PseudoLabelCache
from simtown.camera_render import CameraImage, render_camera
from simtown.config import BASE_TIMESTAMP_US, SCENE_SPACING_US, STREAM_WORLD, SimConfig, scene_rng
from simtown.layout import generate_world
from simtown.lidar_render import LidarSweep, render_lidar
from simtown.nuscenes_writer import write_json
from simtown.pipeline import global_SE3_town
from simtown.rig import CameraCalibration, LidarCalibration, se3_matrix
from simtown.rig import quaternion_wxyz_to_matrix as quat_to_rotation
from simtown.world import KEYFRAME_PERIOD_S, World

MANIFEST_NAME: Final[str] = "SIMTOWN.json"
KEYFRAME_PERIOD_US: Final[int] = round(KEYFRAME_PERIOD_S * 1e6)
#: Beams of the exported lidars: uniform in [-25, +15] deg, the field of view of a Velodyne
#: VLP-32C (AV2's two roof lidars). The real beam spacing is denser near the horizon.
VLP32_ELEVATIONS_DEG: Final[np.ndarray] = np.linspace(-25.0, 15.0, 32)


def scaled_camera(
    channel: str,
    translation_m: tuple[float, float, float],
    rotation_wxyz: tuple[float, float, float, float],
    focal_cx_cy_px: tuple[float, float, float, float],
    full_size_px: tuple[int, int],
    size_px: tuple[int, int],
    time_offset_us: int,
) -> CameraCalibration:
    """A rig camera whose full-resolution pinhole is scaled to the rendered size.

    Args:
        channel: sensor name of the target format.
        translation_m, rotation_wxyz: ``ego_SE3_cam`` (camera x right, y down, z forward).
        focal_cx_cy_px: ``(fx, fy, cx, cy)`` at ``full_size_px``.
        full_size_px: ``(width, height)`` the intrinsics are given for.
        size_px: ``(width, height)`` to render.
        time_offset_us: capture time minus the lidar sweep time.

    Scaling keeps the pixel-edge convention of :mod:`queryocc_pl.geometry.pinhole` (``c' = c s``).
    """
    fx, fy, cx, cy = focal_cx_cy_px
    sx, sy = size_px[0] / full_size_px[0], size_px[1] / full_size_px[1]
    return CameraCalibration(
        channel=channel,
        translation_m=translation_m,
        rotation_wxyz=rotation_wxyz,
        intrinsics=np.array([[fx * sx, 0.0, cx * sx], [0.0, fy * sy, cy * sy], [0.0, 0.0, 1.0]]),
        width_px=int(size_px[0]),
        height_px=int(size_px[1]),
        time_offset_us=int(time_offset_us),
    )


def yaw_camera_rotation_wxyz(yaw_deg: float, pitch_deg: float = 0.0) -> tuple[float, ...]:
    """``ego_SE3_cam`` rotation of a camera looking along ``yaw_deg`` (ego z up, x forward).

    ``pitch_deg`` > 0 tilts it down. The camera frame is x right, y down, z forward.
    """
    from simtown.nuscenes_writer import matrix_to_quaternion_wxyz

    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # ego_R_cam, yaw 0
    tilt = np.array(  # about the camera x axis (right): positive looks down
        [[1.0, 0.0, 0.0], [0.0, np.cos(pitch), -np.sin(pitch)], [0.0, np.sin(pitch), np.cos(pitch)]]
    )
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0, 0, 1.0]])
    return tuple(matrix_to_quaternion_wxyz(rz @ level @ tilt.T))


def lidar_calibration(
    translation_m: tuple[float, float, float],
    rotation_wxyz: tuple[float, float, float, float],
    config: SimConfig,
    elevations_deg: np.ndarray = VLP32_ELEVATIONS_DEG,
) -> LidarCalibration:
    """A rotating lidar of the export rig, sampled as the config asks."""
    return LidarCalibration(
        translation_m=translation_m,
        rotation_wxyz=rotation_wxyz,
        elevations_rad=np.deg2rad(elevations_deg),
        n_azimuth=config.lidar_azimuth_steps,
        max_range_m=config.lidar_max_range_m,
    )


@dataclass(frozen=True)
class ExportScene:
    """One simtown scene as every exporter sees it.

    Attributes:
        index: scene index.
        name: ``scene-NNNN`` (as in the nuScenes output).
        logfile: ``simtown-s<seed>-NNNN`` (the nuScenes ``log.logfile``).
        split: ``train`` or ``val`` (the last ``val_scenes`` scenes are val).
        world: the generated world.
        base_us: time of keyframe 0, microseconds.
        global_SE3_town: ``(4, 4)`` town -> global.
    """

    index: int
    name: str
    logfile: str
    split: str
    world: World
    base_us: int
    global_SE3_town: np.ndarray

    @property
    def n_objects(self) -> int:
        return len(self.world.objects.train_id)

    def keyframe_us(self, frame: int) -> int:
        return self.base_us + frame * KEYFRAME_PERIOD_US

    def time_s(self, t_us: int) -> float:
        """Scene time (seconds since keyframe 0) of an absolute timestamp."""
        return (t_us - self.base_us) * 1e-6

    def global_SE3_ego(self, t_us: int) -> np.ndarray:  # noqa: N802 (frame-named transform)
        """``(4, 4)`` float64 ego pose in the global frame at ``t_us``."""
        return self.global_SE3_town @ self.world.town_SE3_ego(self.time_s(t_us))

    def render_camera(
        self, cam: CameraCalibration, t_us: int, with_rgb: bool = True
    ) -> CameraImage:
        """Render ``cam`` at its capture time ``t_us`` (objects and ego posed at that time)."""
        t_s = self.time_s(t_us)
        town_SE3_cam = self.world.town_SE3_ego(t_s) @ cam.ego_SE3_cam
        prims = self.world.primitives_at(t_s)
        return render_camera(
            prims, self.n_objects, self.world.ground, town_SE3_cam, cam, with_rgb=with_rgb
        )

    def render_lidar(self, lidar: LidarCalibration, t_us: int) -> LidarSweep:
        """One instantaneous sweep at ``t_us``; points in the lidar frame."""
        t_s = self.time_s(t_us)
        town_SE3_lidar = self.world.town_SE3_ego(t_s) @ lidar.ego_SE3_lidar
        prims = self.world.primitives_at(t_s)
        return render_lidar(prims, self.n_objects, self.world.ground, town_SE3_lidar, lidar)


def load_scene(config: SimConfig, index: int) -> ExportScene:
    """Scene ``index`` of ``config``, the same world as ``queryocc-sim`` renders for it."""
    world = generate_world(scene_rng(config, index, STREAM_WORLD), config.frames)
    return ExportScene(
        index=index,
        name=f"scene-{index:04d}",
        logfile=f"simtown-s{config.seed}-{index:04d}",
        split="val" if index >= config.scenes - config.val_scenes else "train",
        world=world,
        base_us=BASE_TIMESTAMP_US + index * SCENE_SPACING_US,
        global_SE3_town=global_SE3_town(world),
    )


def sweep_times_us(scene: ExportScene, frames: int, sweeps_per_keyframe: int) -> list[int]:
    """Lidar sweep times: ``sweeps_per_keyframe`` per 0.5 s keyframe period, keyframes included.

    The last sweep is the last keyframe (no sweeps after it), so sweep ``k * sweeps_per_keyframe``
    is keyframe ``k``: a loader that keeps every ``sweeps_per_keyframe``-th sweep gets exactly
    the keyframes.
    """
    if sweeps_per_keyframe < 1:
        raise ValueError(f"sweeps_per_keyframe must be >= 1, got {sweeps_per_keyframe}")
    n = (frames - 1) * sweeps_per_keyframe + 1
    return [scene.base_us + (j * KEYFRAME_PERIOD_US) // sweeps_per_keyframe for j in range(n)]


def stable_bytes(n_bytes: int, *parts: object) -> bytes:
    """Deterministic ``n_bytes`` of ``parts`` (tokens, ids): reruns write identical files."""
    key = "|".join(["simtown-export", *map(str, parts)])
    return hashlib.blake2b(key.encode(), digest_size=n_bytes).digest()


def rotation_matrix(rotation_wxyz: tuple[float, ...]) -> np.ndarray:
    """(3, 3) float64 of a wxyz quaternion."""
    return quat_to_rotation(rotation_wxyz)


def sensor_pose(translation_m: tuple[float, ...], rotation_wxyz: tuple[float, ...]) -> np.ndarray:
    """(4, 4) float64 ``dst_SE3_src`` from a translation and a wxyz quaternion."""
    return se3_matrix(rotation_matrix(rotation_wxyz), translation_m)


def write_pseudolabels(
    cache: PseudoLabelCache, rel: str, image: CameraImage, sky_depth_m: float = 0.0
) -> None:
    """Store the renderer's exact depth and semantics as the image's pseudo-labels.

    Sky pixels get ``sky_depth_m`` (when > 0) as in the nuScenes output's cache: a metric-depth
    network returns a far depth there, which makes free-space rays.
    """
    depth = image.depth_m
    if sky_depth_m > 0:
        depth = np.where(depth > 0, depth, np.float32(sky_depth_m))
    cache.write_depth(rel, depth)
    cache.write_semantics(rel, image.train_id)


def export_parameters(config: SimConfig, fmt: str, **extra: Any) -> dict[str, Any]:
    """What ``SIMTOWN.json`` records for an export (compared on reruns)."""
    return {"format": fmt, **config.as_dict(), **extra}


def export_status(out: Path, parameters: dict[str, Any]) -> bool:
    """True when ``out`` holds a finished export made with ``parameters``.

    Raises:
        ValueError: ``out`` holds an export made with other parameters (both are named).
    """
    path = out / MANIFEST_NAME
    if not path.is_file():
        return False
    try:
        found = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(
            f"{path}: corrupt export manifest ({err}); delete it to regenerate"
        ) from err
    if found != parameters:
        raise ValueError(
            f"{path}: the export there was made with {found}, not {parameters}; use another "
            "folder or delete the old export"
        )
    return True


def finish_export(out: Path, parameters: dict[str, Any]) -> None:
    """Mark ``out`` complete (written last, atomically)."""
    write_json(out / MANIFEST_NAME, parameters)
