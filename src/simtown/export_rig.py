"""simtown -> rig logs: the nuScenes output's scenes as a user's own recordings would be stored.

Layout written (docs/datasets.md, "Rig logs"; read by
:class:`~queryocc_pl.data.rig_log_datamodule.RigLogDataModule`)::

    <out>/splits.json                               {"train": [...], "val": [...]}
    <out>/logs/scene-NNNN/rig.yaml                  the six cameras and LIDAR_TOP
    <out>/logs/scene-NNNN/poses.csv                 world_SE3_ego at every image and sweep time
    <out>/logs/scene-NNNN/cameras/<CAM_*>/<timestamp_ns>.jpg
    <out>/logs/scene-NNNN/lidar/<timestamp_ns>.npy  float32 (N, 4) x y z intensity, lidar frame
    <out>/SIMTOWN.json                              written last (see export_common)

Everything is what ``queryocc-sim`` writes for the same :class:`SimConfig` in nuScenes layout:
the same worlds, the nuScenes rig (:mod:`simtown.rig`), each camera at its own capture time
(the staggered nuScenes offsets, so the cameras are not triggered together), the keyframe and
non-key lidar sweeps, the ego poses in the same global frame, and the very same JPEG bytes
(rendered and encoded the same way) — a rig log of the nuScenes scenes that the rig-log loader
must read into the nuScenes loader's samples.

``distorted=True`` records the cameras through lenses instead (:mod:`simtown.lens_distortion`:
the front cameras OpenCV radial-tangential, the back ones fisheye, with the pinhole ``K``): each
image is its pinhole rendering, on a canvas large enough for the lens, remapped through the
distortion, and ``rig.yaml`` gives the model and coefficients.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

import numpy as np
import yaml

from queryocc_pl.atomic_io import atomic_write_bytes
from queryocc_pl.geometry.undistortion import CameraLens
from simtown.camera_render import render_camera
from simtown.config import SimConfig
from simtown.export_common import (
    ExportScene,
    export_parameters,
    export_status,
    finish_export,
    load_scene,
)
from simtown.lens_distortion import distorted_view, export_lens
from simtown.lidar_render import render_lidar
from simtown.nuscenes_writer import matrix_to_quaternion_wxyz, write_jpeg
from simtown.rig import CameraCalibration, Rig
from simtown.world import KEYFRAME_PERIOD_S

FORMAT: Final[str] = "rig"
KEYFRAME_PERIOD_US: Final[int] = int(KEYFRAME_PERIOD_S * 1e6)  # as the nuScenes pipeline


def _scene_s(scene: ExportScene, t_us: int) -> float:
    """Scene time of ``t_us``, computed as the nuScenes pipeline does (the same float, so the
    same poses and the same pixels)."""
    return (t_us - scene.base_us) / 1e6


def lenses(rig: Rig, distorted: bool) -> dict[str, CameraLens]:
    """Camera channel -> its lens (pinhole, or :func:`~simtown.lens_distortion.export_lens`)."""
    out = {}
    for cam in rig.cameras:
        model, coefficients = export_lens(cam.channel) if distorted else ("pinhole", ())
        out[cam.channel] = CameraLens(
            model, cam.intrinsics, coefficients, cam.width_px, cam.height_px
        )
    return out


def rig_yaml(rig: Rig, camera_lenses: dict[str, CameraLens]) -> dict[str, Any]:
    """The ``rig.yaml`` of ``rig`` (plain Python numbers: YAML writes them round-trip exact)."""

    def transform(translation: tuple[float, ...], rotation: tuple[float, ...]) -> dict:
        return {
            "translation_m": [float(v) for v in translation],
            "rotation_wxyz": [float(v) for v in rotation],
        }

    cameras = []
    for cam in rig.cameras:
        lens = camera_lenses[cam.channel]
        k = cam.intrinsics
        cameras.append(
            {
                "name": cam.channel,
                "model": lens.model,
                "width_px": int(cam.width_px),
                "height_px": int(cam.height_px),
                "intrinsics": [float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])],
                "distortion": [float(v) for v in lens.distortion],
                "ego_SE3_cam": transform(cam.translation_m, cam.rotation_wxyz),
            }
        )
    lidar = {"ego_SE3_lidar": transform(rig.lidar.translation_m, rig.lidar.rotation_wxyz)}
    return {"cameras": cameras, "lidar": lidar}


def write_poses_csv(path: Path, poses: dict[int, np.ndarray]) -> None:
    """``poses.csv`` of ``{timestamp_ns: world_SE3_ego}``, in time order, full precision."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["timestamp_ns", "tx_m", "ty_m", "tz_m", "qw", "qx", "qy", "qz"])
    for t_ns in sorted(poses):
        pose = poses[t_ns]
        quat = matrix_to_quaternion_wxyz(pose[:3, :3])
        writer.writerow([t_ns, *(repr(float(v)) for v in (*pose[:3, 3], *quat))])
    atomic_write_bytes(path, buffer.getvalue().encode())


def _camera_image(
    scene: ExportScene, cam: CameraCalibration, lens: CameraLens, t_us: int
) -> np.ndarray:
    """``cam``'s image at ``t_us``: rendered as the nuScenes pipeline renders it, then, for a
    distorted lens, rendered on a larger canvas and remapped through the lens."""
    t_s = _scene_s(scene, t_us)
    world = scene.world
    town_SE3_cam = world.town_SE3_ego(t_s) @ cam.ego_SE3_cam
    prims = world.primitives_at(t_s)
    if not lens.is_distorted:
        return render_camera(prims, scene.n_objects, world.ground, town_SE3_cam, cam).rgb
    view = distorted_view(cam, lens)
    canvas = render_camera(prims, scene.n_objects, world.ground, town_SE3_cam, view.canvas)
    return view.distort(canvas.rgb)


def export_rig_log(scene: ExportScene, config: SimConfig, log_dir: Path, distorted: bool) -> int:
    """Write one scene as the rig log ``log_dir``; returns the images written."""
    rig = config.rig()
    camera_lenses = lenses(rig, distorted)
    log_dir.mkdir(parents=True, exist_ok=True)
    (log_dir / "rig.yaml").write_text(
        yaml.safe_dump(rig_yaml(rig, camera_lenses), sort_keys=False, default_flow_style=None)
    )
    poses: dict[int, np.ndarray] = {}
    n_images = 0
    for k in range(config.frames):
        key_us = scene.base_us + k * KEYFRAME_PERIOD_US
        for cam in rig.cameras:
            cam_us = key_us + cam.time_offset_us
            rgb = _camera_image(scene, cam, camera_lenses[cam.channel], cam_us)
            write_jpeg(log_dir / "cameras" / cam.channel / f"{cam_us * 1000}.jpg", rgb)
            poses[cam_us * 1000] = scene.global_SE3_town @ scene.world.town_SE3_ego(
                _scene_s(scene, cam_us)
            )
            n_images += 1
        n_sweeps = config.sweeps if k + 1 < config.frames else 0  # none after the last keyframe
        for j in range(n_sweeps + 1):
            t_us = key_us + (j * KEYFRAME_PERIOD_US) // (n_sweeps + 1)
            t_s = _scene_s(scene, t_us)
            town_SE3_lidar = scene.world.town_SE3_ego(t_s) @ rig.lidar.ego_SE3_lidar
            prims = scene.world.primitives_at(t_s)
            sweep = render_lidar(
                prims, scene.n_objects, scene.world.ground, town_SE3_lidar, rig.lidar
            )
            buffer = io.BytesIO()
            np.save(buffer, np.ascontiguousarray(sweep.points[:, :4], dtype=np.float32))
            atomic_write_bytes(log_dir / "lidar" / f"{t_us * 1000}.npy", buffer.getvalue())
            poses[t_us * 1000] = scene.global_SE3_town @ scene.world.town_SE3_ego(t_s)
    write_poses_csv(log_dir / "poses.csv", poses)
    return n_images


def export_rig(
    config: SimConfig,
    out: Path,
    distorted: bool = False,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Write every scene of ``config`` as a rig log ``out/logs/scene-NNNN`` and the split file.

    Args:
        config: the simtown parameters (those of the nuScenes output of these scenes).
        out: the rig-log root (the ``RigLogDataModule`` ``root``).
        distorted: record the cameras through lenses (module docstring).
        progress: called with 1 after each scene.

    Returns:
        ``out``. A finished export with the same parameters is left as is; each log is written
        under ``out/.partial`` and moved into ``logs/`` when complete.

    Raises:
        ValueError: ``out`` holds an export made with other parameters.
    """
    out = Path(out)
    parameters = export_parameters(config, FORMAT, distorted=distorted)
    if export_status(out, parameters):
        return out
    splits: dict[str, list[str]] = {"train": [], "val": []}
    for index in range(config.scenes):
        scene = load_scene(config, index)
        final = out / "logs" / scene.name
        if not final.is_dir():
            partial = out / ".partial" / scene.name
            shutil.rmtree(partial, ignore_errors=True)
            export_rig_log(scene, config, partial, distorted)
            final.parent.mkdir(parents=True, exist_ok=True)
            partial.rename(final)
        splits[scene.split].append(scene.name)
        if progress is not None:
            progress(1)
    shutil.rmtree(out / ".partial", ignore_errors=True)
    atomic_write_bytes(out / "splits.json", json.dumps(splits, indent=1).encode())
    finish_export(out, parameters)
    return out
