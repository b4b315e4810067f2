"""Generate one simtown scene: render every keyframe and sweep, and write files and table rows.

The scene's world and noise come from its own generators (:func:`simtown.config.scene_rng`);
its table rows are returned and written as the scene's fragment (:mod:`simtown.fragments`),
which :func:`simtown.fragments.finalize` merges into the dataset.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

import numpy as np

from queryocc_pl.pseudolabels import PseudoLabelCache
from simtown import nuscenes_writer as nw
from simtown.camera_render import render_camera
from simtown.config import (
    BASE_TIMESTAMP_US,
    DATASET_NAME,
    SCENE_SPACING_US,
    STREAM_NOISE,
    STREAM_WORLD,
    VERSION,
    SimConfig,
    scene_name,
    scene_rng,
)
from simtown.fragments import fragment_path
from simtown.layout import generate_world
from simtown.lidar_render import render_lidar
from simtown.lidarseg import lidarseg_filename, point_labels, write_lidarseg_bin
from simtown.occupancy import camera_visibility, lidar_visibility, occupancy_semantics
from simtown.pseudo_noise import flip_labels, noisy_depth
from simtown.rig import LIDAR_CHANNEL
from simtown.world import KEYFRAME_PERIOD_S, World

ANNOTATION_RANGE_M: Final[float] = 80.0


def global_SE3_town(world: World) -> np.ndarray:  # noqa: N802 (frame-named transform)
    """(4, 4) town to global: the town's lower corner is the global (map) origin."""
    out = np.eye(4)
    out[0, 3] = -world.ground.origin_m[0]
    out[1, 3] = -world.ground.origin_m[1]
    return out


def generate_scene(
    config: SimConfig,
    root: Path,
    index: int,
    progress: Callable[[int], None] | None = None,
    timings: dict[str, float] | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """Render scene ``index`` into ``root``; returns its table rows (also written as fragment)."""
    clock = _Clock(timings)
    seed = config.seed
    world = generate_world(scene_rng(config, index, STREAM_WORLD), config.frames)
    noise_rng = scene_rng(config, index, STREAM_NOISE)
    clock.lap("world")
    rig, label_rig = config.rig(), config.label_rig()
    cache = PseudoLabelCache(root / "pseudolabels", DATASET_NAME)
    name = scene_name(index)
    logfile = f"simtown-s{seed}-{index:04d}"
    g_T_town = global_SE3_town(world)
    base_us = BASE_TIMESTAMP_US + index * SCENE_SPACING_US
    n_objects = len(world.objects.train_id)
    things = np.array([c != "" for c in world.objects.category])
    period_us = int(KEYFRAME_PERIOD_S * 1e6)

    log_token = nw.make_token(seed, name, "log")
    map_token = nw.make_token(seed, name, "map")
    nw.write_map_png(root / "maps" / f"{map_token}.png", world.ground)
    tables: dict[str, list[dict[str, Any]]] = defaultdict(list)
    tables["log"].append(
        {
            "token": log_token,
            "logfile": logfile,
            "vehicle": "simtown-ego",
            "date_captured": "2023-11-14",
            "location": "simtown",
        }
    )
    tables["map"].append(
        {
            "category": "semantic_prior",
            "token": map_token,
            "filename": f"maps/{map_token}.png",
            "log_tokens": [log_token],
        }
    )
    sample_tokens = [nw.make_token(seed, name, "sample", k) for k in range(config.frames)]
    channel_rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    annotations: dict[int, list[dict[str, Any]]] = defaultdict(list)

    def add_sample_data(
        channel: str, frame: int, sweep: int, t_us: int, key: bool, rel: str, size: tuple[int, int]
    ) -> str:
        token = nw.make_token(seed, name, "sample_data", channel, frame, sweep)
        t_s = (t_us - base_us) / 1e6
        tables["ego_pose"].append(nw.pose_record(token, t_us, g_T_town @ world.town_SE3_ego(t_s)))
        nearest = frame if (t_us - (base_us + frame * period_us)) * 2 < period_us else frame + 1
        channel_rows[channel].append(
            {
                "token": token,
                "sample_token": sample_tokens[min(nearest, config.frames - 1)],
                "ego_pose_token": token,
                "calibrated_sensor_token": nw.make_token(seed, "calibrated_sensor", channel),
                "timestamp": int(t_us),
                "fileformat": "pcd" if channel == LIDAR_CHANNEL else "jpg",
                "is_key_frame": key,
                "height": size[1],
                "width": size[0],
                "filename": rel,
            }
        )
        return token

    for k in range(config.frames):
        key_us = base_us + k * period_us
        t_key = k * KEYFRAME_PERIOD_S
        town_T_ego_key = world.town_SE3_ego(t_key)
        camera_mask = np.zeros((200, 200, 16), bool)
        # Silhouettes (for visibility levels) only of things that can be annotated.
        box_centres = world.object_boxes_at(t_key)[0]
        in_range = (
            np.linalg.norm(box_centres[:, :2] - town_T_ego_key[:2, 3], axis=1) < ANNOTATION_RANGE_M
        )
        counted = things & in_range
        visible_px = np.zeros(n_objects, np.int64)
        silhouette_px = np.zeros(n_objects, np.int64)
        for cam, label_cam in zip(rig.cameras, label_rig.cameras, strict=False):
            cam_us = key_us + cam.time_offset_us
            t_cam = (cam_us - base_us) / 1e6
            prims = world.primitives_at(t_cam)
            town_T_cam = world.town_SE3_ego(t_cam) @ cam.ego_SE3_cam
            image = render_camera(
                prims, n_objects, world.ground, town_T_cam, cam, count_objects=counted
            )
            clock.lap("render_cameras")
            rel = f"samples/{cam.channel}/{logfile}__{cam.channel}__{cam_us}.jpg"
            nw.write_jpeg(root / rel, image.rgb)
            add_sample_data(cam.channel, k, 0, cam_us, True, rel, (cam.width_px, cam.height_px))
            ids = image.object_id[image.object_id >= 0]
            visible_px += np.bincount(ids, minlength=n_objects)
            silhouette_px += image.silhouette_px
            cam_T_ego_key = np.linalg.inv(town_T_cam) @ town_T_ego_key
            camera_mask |= camera_visibility(image.depth_m, cam, cam_T_ego_key)
            clock.lap("mask_camera")
            labels = image
            if label_cam.width_px != cam.width_px:
                labels = render_camera(
                    prims, n_objects, world.ground, town_T_cam, label_cam, with_rgb=False
                )
            pseudo_depth = noisy_depth(labels.depth_m, config.depth_noise, noise_rng)
            if config.sky_depth_m > 0:
                pseudo_depth = np.where(labels.depth_m > 0, pseudo_depth, config.sky_depth_m)
            cache.write_depth(rel, pseudo_depth)
            cache.write_semantics(rel, flip_labels(labels.train_id, config.label_flip, noise_rng))
            clock.lap("pseudolabels")
        # Lidar keyframe and the sweeps up to the next keyframe.
        n_sweeps = config.sweeps if k + 1 < config.frames else 0
        for j in range(n_sweeps + 1):
            t_us = key_us + (j * period_us) // (n_sweeps + 1)
            t_s = (t_us - base_us) / 1e6
            prims = world.primitives_at(t_s)
            town_T_lidar = world.town_SE3_ego(t_s) @ rig.lidar.ego_SE3_lidar
            sweep = render_lidar(prims, n_objects, world.ground, town_T_lidar, rig.lidar)
            clock.lap("render_lidar")
            folder = "samples" if j == 0 else "sweeps"
            rel = f"{folder}/{LIDAR_CHANNEL}/{logfile}__{LIDAR_CHANNEL}__{t_us}.pcd.bin"
            nw.write_pcd_bin(root / rel, sweep.points)
            sd_token = add_sample_data(LIDAR_CHANNEL, k, j, t_us, j == 0, rel, (0, 0))
            if j == 0:
                seg_rel = lidarseg_filename(VERSION, sd_token)
                labels = point_labels(sweep.train_id, sweep.object_id, world.objects.category)
                write_lidarseg_bin(root / seg_rel, labels)
                tables["lidarseg"].append(
                    {
                        "token": nw.make_token(seed, name, "lidarseg", k),
                        "sample_data_token": sd_token,
                        "filename": seg_rel,
                    }
                )
                lidar_T_ego = np.linalg.inv(rig.lidar.ego_SE3_lidar)
                lidar_mask = lidar_visibility(sweep.range_image_m, rig.lidar, lidar_T_ego)
                key_points = np.bincount(sweep.object_id[sweep.object_id >= 0], minlength=n_objects)
                clock.lap("mask_lidar")
        semantics = occupancy_semantics(world.primitives_at(t_key), world.ground, town_T_ego_key)
        clock.lap("occupancy")
        gt = root / "gts" / name / sample_tokens[k] / "labels.npz"
        nw.write_occ3d_labels(gt, semantics, lidar_mask, camera_mask)
        tables["sample"].append(
            {
                "token": sample_tokens[k],
                "timestamp": int(key_us),
                "scene_token": nw.make_token(seed, name, "scene"),
            }
        )
        _annotate(
            world,
            config,
            name,
            k,
            sample_tokens[k],
            t_key,
            g_T_town,
            things,
            key_points,
            visible_px,
            silhouette_px,
            annotations,
        )
        clock.lap("write")
        if progress is not None:
            progress(1)

    nw.link_chain(tables["sample"])
    for rows in channel_rows.values():
        rows.sort(key=lambda r: r["timestamp"])
        nw.link_chain(rows)
        tables["sample_data"].extend(rows)
    for oid in sorted(annotations):
        rows = annotations[oid]
        nw.link_chain(rows)
        tables["sample_annotation"].extend(rows)
        tables["instance"].append(
            {
                "token": nw.make_token(seed, name, "instance", oid),
                "category_token": nw.CATEGORY_TOKEN[world.objects.category[oid]],
                "nbr_annotations": len(rows),
                "first_annotation_token": rows[0]["token"],
                "last_annotation_token": rows[-1]["token"],
            }
        )
    tables["scene"].append(
        {
            "token": nw.make_token(seed, name, "scene"),
            "log_token": log_token,
            "nbr_samples": config.frames,
            "first_sample_token": sample_tokens[0],
            "last_sample_token": sample_tokens[-1],
            "name": name,
            "description": f"simtown seed {seed}, ego at {world.ego_speed_mps:.1f} m/s",
        }
    )
    out = {t: list(tables[t]) for t in nw.SCENE_TABLES}
    nw.write_json(fragment_path(root, index), {"config": config.as_dict(), "tables": out})
    return out


def _annotate(
    world: World,
    config: SimConfig,
    name: str,
    frame: int,
    sample_token: str,
    t_s: float,
    g_T_town: np.ndarray,
    things: np.ndarray,
    lidar_points: np.ndarray,
    visible_px: np.ndarray,
    silhouette_px: np.ndarray,
    annotations: dict[int, list[dict[str, Any]]],
) -> None:
    """Box annotations of the things within range that a camera or the lidar sees."""
    centres, sizes, yaws = world.object_boxes_at(t_s)
    ego_xy = world.town_SE3_ego(t_s)[:2, 3]
    near = np.linalg.norm(centres[:, :2] - ego_xy, axis=1) < ANNOTATION_RANGE_M
    seen = (lidar_points > 0) | (visible_px > 0)
    moving = world.objects.is_moving
    for oid in np.flatnonzero(things & near & seen):
        category = world.objects.category[oid]
        fraction = visible_px[oid] / silhouette_px[oid] if silhouette_px[oid] > 0 else 0.0
        centre_global = g_T_town[:3, :3] @ centres[oid] + g_T_town[:3, 3]
        annotations[int(oid)].append(
            {
                "token": nw.make_token(config.seed, name, "annotation", int(oid), frame),
                "sample_token": sample_token,
                "instance_token": nw.make_token(config.seed, name, "instance", int(oid)),
                "visibility_token": nw.visibility_token(float(fraction)),
                "attribute_tokens": [
                    nw.ATTRIBUTE_TOKEN[a] for a in nw.attribute_names(category, bool(moving[oid]))
                ],
                "translation": [float(v) for v in centre_global],
                "size": [float(v) for v in sizes[oid]],
                "rotation": nw.yaw_quaternion_wxyz(float(yaws[oid])),
                "num_lidar_pts": int(lidar_points[oid]),
                "num_radar_pts": 0,
            }
        )


class _Clock:
    """Accumulates wall time per stage into ``timings`` (no-op when None)."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.last = time.perf_counter()

    def lap(self, stage: str) -> None:
        if self.timings is None:
            return
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - self.last
        self.last = now
