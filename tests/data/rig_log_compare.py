"""What the rig-log tests share: the loader settings that make a rig log's samples comparable
with the nuScenes datamodule's on the same simtown scenes, the session simtown's parameters, and
the comparisons (files of the same capture, images to interpolation error, samples of a
distorted export)."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import torch

from queryocc_pl.data.batch import QueryOccSample
from queryocc_pl.supervision.config import SupervisionConfig
from simtown.config import SimConfig

#: lidar supervision without the nuScenes cache's semantics (a rig log has no cache)
SUPERVISION = SupervisionConfig(
    source="lidar", use_semantics=False, offsets=(-1, 0, 1), n_queries=2048, points_per_frame=1500
)
LOADER = {
    "image_size": (64, 160),
    "supervision": SUPERVISION,
    "num_workers": 0,
    "pin_memory": False,
}
#: what a rig log cannot have (Occ3D ground truth and RayIoU origins of the nuScenes val split)
NUSCENES_ONLY = {"occ3d_semantics", "mask_camera", "ray_origins"}


def session_config(simtown_root: Path) -> SimConfig:
    """The session simtown's own parameters (its SIMTOWN.json)."""
    recorded = json.loads((simtown_root / "SIMTOWN.json").read_text())
    names = {f.name for f in dataclasses.fields(SimConfig)}
    return SimConfig(**{k: v for k, v in recorded.items() if k in names})


def nuscenes_image(simtown_root: Path, rig_image: Path) -> Path:
    """The nuScenes file of the same camera and capture time as a rig-log image."""
    channel, t_us = rig_image.parent.name, int(rig_image.stem) // 1000
    (match,) = (simtown_root / "samples" / channel).glob(f"*__{channel}__{t_us}.jpg")
    return match


def border_error(undistorted: np.ndarray, reference: np.ndarray, shift_px: float = 0.0) -> float:
    """Mean absolute difference (0..255) 4 px away from the borders, ``undistorted`` shifted by
    ``shift_px`` along both axes first (bilinear)."""
    if shift_px:
        h, w = reference.shape[:2]
        matrix = np.float32([[1, 0, shift_px], [0, 1, shift_px]])
        undistorted = cv2.warpAffine(undistorted, matrix, (w, h), flags=cv2.INTER_LINEAR)
    diff = np.abs(undistorted.astype(np.float64) - reference.astype(np.float64))
    return float(diff[4:-4, 4:-4].mean())


def assert_distorted_sample_matches(reference: QueryOccSample, got: QueryOccSample) -> None:
    """A sample of a distorted rig log against the nuScenes sample of the same keyframe: the
    geometry to 1e-5, queries and targets bit for bit, the network input (normalised, 64x160)
    3 px from the borders to interpolation error only (measured 0.076-0.101 over the session
    simtown's training samples, about 4-6 grey levels)."""
    a, b = reference, got
    torch.testing.assert_close(b.intrinsics, a.intrinsics, rtol=0, atol=1e-5)
    torch.testing.assert_close(b.ego_SE3_cam, a.ego_SE3_cam, rtol=0, atol=1e-5)
    torch.testing.assert_close(b.cam_time_s, a.cam_time_s, rtol=0, atol=1e-5)
    assert torch.equal(b.queries, a.queries)
    assert torch.equal(b.occ, a.occ)
    error = (b.images - a.images).abs()[..., 3:-3, 3:-3]
    assert error.mean() < 0.15, error.mean()


# ----------------------------------------------------------- `queryocc-cli fit` on a rig-log root
#: a tiny distorted export for the fit runs (2 scenes of 3 keyframes, one of them val)
FIT_CONFIG = SimConfig(
    scenes=2, frames=3, seed=2, val_scenes=1, image_width=160, image_height=90,
    lidar_azimuth_steps=256,
)  # fmt: skip


def fit_arguments(config_path: Path, root: Path, out: Path) -> list[str]:
    """``queryocc-cli fit`` of ``configs/rig.yaml`` on ``root``: 2 CPU steps, one validation at
    step 2 on 2 batches, the CSV logger and checkpoints under ``out``."""
    return [
        "fit",
        "--config",
        str(config_path),
        f"--data.init_args.root={root}",
        "--data.init_args.supervision.n_queries=4096",
        "--data.init_args.supervision.points_per_frame=2000",
        "--trainer.max_steps=2",
        "--trainer.val_check_interval=2",
        "--trainer.limit_val_batches=2",
        "--trainer.accelerator=cpu",
        "--trainer.logger=lightning.pytorch.loggers.CSVLogger",
        f"--trainer.logger.init_args.save_dir={out}",
        f"--trainer.default_root_dir={out}",
        "--trainer.enable_progress_bar=false",
        "--trainer.enable_model_summary=false",
    ]


def assert_validated_once(out: Path) -> None:
    """One validation at step 2 logged the supervision loss and the ground-truth-free depth
    figures (``val/depth_abs_rel``, what the config's checkpoint monitors), and the best
    checkpoint is that step's."""
    (metrics,) = out.rglob("metrics.csv")
    rows = list(csv.DictReader(metrics.open()))
    validated = [r for r in rows if r.get("val/loss")]
    assert len(validated) == 1  # one validation, at step 2
    assert float(validated[0]["val/loss"]) > 0
    assert float(validated[0]["val/depth_abs_rel"]) > 0
    assert 0 <= float(validated[0]["val/depth_delta1"]) <= 1
    assert [p.name for p in out.rglob("best-*.ckpt")] == ["best-step=2.ckpt"]


def rosbag_import_arguments(bag: Path, out: Path, *extra: str, odometry: bool = True) -> list[str]:
    """``queryocc-import rosbag`` arguments for a bag of ``simtown.export_rosbag`` (every camera
    of the nuScenes rig, named as in its rig.yaml; the lidar; poses from odometry, else /tf)."""
    from simtown.export_rosbag import LIDAR_TOPIC, ODOMETRY_TOPIC, image_topic

    cameras = [f"{image_topic(cam.channel)}={cam.channel}" for cam in SimConfig().rig().cameras]
    poses = ["--odometry", ODOMETRY_TOPIC] if odometry else []
    return [
        "rosbag", str(bag), "--out", str(out), "--cameras", *cameras, "--lidar", LIDAR_TOPIC,
        *poses, "--no-progress", *extra,
    ]  # fmt: skip
