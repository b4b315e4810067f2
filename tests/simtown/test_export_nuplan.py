"""simtown -> nuPlan layout: the ORM schema, loads through NuPlanDataModule, geometry consistent."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
import torch

from queryocc_pl.data.nuplan_datamodule import NuPlanDataModule
from queryocc_pl.data.nuplan_dataset import read_nuplan_lidar, read_pcd
from queryocc_pl.data.nuplan_db import NUPLAN_CAMERAS, build_nuplan_index
from queryocc_pl.geometry import project, se3_apply, se3_inverse
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.supervision.config import SupervisionConfig
from simtown.config import SimConfig
from simtown.export_nuplan import export_nuplan

CONFIG = SimConfig(
    scenes=1, frames=2, seed=5, image_width=160, image_height=90, val_scenes=0,
    lidar_azimuth_steps=256,
)  # fmt: skip
LOG = "simtown-s5-0000"


@pytest.fixture(scope="module")
def nuplan_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_nuplan(CONFIG, tmp_path_factory.mktemp("simtown-nuplan"), pseudolabels=True)


def _columns(con: sqlite3.Connection, table: str) -> list[str]:
    return [r[1] for r in con.execute(f"PRAGMA table_info({table})")]


def test_database_has_the_nuplan_orm_schema_and_8_byte_tokens(nuplan_root: Path) -> None:
    db = nuplan_root / "splits" / "trainval" / f"{LOG}.db"
    con = sqlite3.connect(db)
    try:
        assert _columns(con, "image") == [
            "token", "next_token", "prev_token", "ego_pose_token", "camera_token",
            "filename_jpg", "timestamp",
        ]  # fmt: skip
        assert _columns(con, "lidar_pc") == [
            "token", "next_token", "prev_token", "ego_pose_token", "lidar_token",
            "scene_token", "filename", "timestamp",
        ]  # fmt: skip
        assert len(_columns(con, "ego_pose")) == 20
        # 20 Hz lidar_pc over the 0.5 s between the two keyframes: 11 rows, 50 ms apart
        rows = con.execute("SELECT token, timestamp, prev_token FROM lidar_pc ORDER BY timestamp")
        rows = rows.fetchall()
        assert len(rows) == 11
        assert set(np.diff([r[1] for r in rows]).tolist()) == {50_000}
        assert all(isinstance(r[0], bytes) and len(r[0]) == 8 for r in rows)
        assert rows[0][2] is None  # a linked chain
        assert rows[1][2] == rows[0][0]
        assert con.execute("SELECT COUNT(*) FROM image").fetchone()[0] == 16  # 8 cams x 2 keys
        channels = [r[0] for r in con.execute("SELECT channel FROM camera")]
        assert channels == list(NUPLAN_CAMERAS)
    finally:
        con.close()
    cloud = read_pcd(next((nuplan_root / "sensor_blobs" / LOG / "MergedPointCloud").glob("*.pcd")))
    assert cloud.dtype.names == ("x", "y", "z", "intensity", "ring", "lidar_info")


def test_loads_through_the_nuplan_datamodule_unchanged(nuplan_root: Path) -> None:
    sup = SupervisionConfig(source="lidar", offsets=(0, 1), n_queries=2048, points_per_frame=1500)
    dm = NuPlanDataModule(str(nuplan_root), image_size=(96, 256), supervision=sup)
    dm.setup("fit")
    assert len(dm.train_set) == 2  # default 2 Hz keyframes of the 20 Hz rows
    sample = dm.train_set[0]
    assert sample.images.shape == (8, 3, 96, 256)
    assert sample.occ.sum().item() == 1024
    assert torch.isclose(sample.queries[:, 3].unique(), torch.tensor([0.0, 0.5])).all()
    for cam in range(8):
        assert (sample.depth[cam] > 0).float().mean() > 0.5, NUPLAN_CAMERAS[cam]
    # cache semantics label the lidar points the cameras see (their +-19 deg vertical field of
    # view misses the lowest beams near the car: 0.77 here)
    assert (sample.sem[sample.occ == 1] >= 0).float().mean() > 0.7


def test_lidar_agrees_with_the_rendered_depth_of_every_camera(nuplan_root: Path) -> None:
    index = build_nuplan_index(nuplan_root / "splits" / "trainval", nuplan_root / "sensor_blobs")
    key = index.keyframes[0]
    points_lidar = torch.from_numpy(
        read_nuplan_lidar(nuplan_root / "sensor_blobs" / key.lidar_filename)
    )
    global_SE3_lidar = torch.from_numpy(key.global_SE3_ego @ index.ego_SE3_lidar[LOG])
    cache = PseudoLabelCache(nuplan_root / "pseudolabels")
    for cam in key.cameras:
        cam_SE3_lidar = se3_inverse(torch.from_numpy(cam.world_SE3_ego @ cam.ego_SE3_cam))
        uv, z = project(
            se3_apply((cam_SE3_lidar @ global_SE3_lidar).float(), points_lidar),
            torch.from_numpy(cam.intrinsics).float(),
        )
        u, v = uv[:, 0].floor().long(), uv[:, 1].floor().long()
        inside = (z > 1) & (u >= 0) & (u < cam.width_px) & (v >= 0) & (v < cam.height_px)
        rendered = torch.from_numpy(cache.read_depth(cam.filename).astype(np.float32))
        close = (rendered[v[inside], u[inside]] - z[inside]).abs() < 0.05 * z[inside] + 0.1
        assert inside.sum() > 300, cam.channel
        assert close.float().mean() > 0.8, (cam.channel, close.float().mean())


def test_rerun_is_a_no_op(nuplan_root: Path) -> None:
    db = nuplan_root / "splits" / "trainval" / f"{LOG}.db"
    before = db.stat().st_mtime_ns
    export_nuplan(CONFIG, nuplan_root, pseudolabels=True)
    assert db.stat().st_mtime_ns == before
    with pytest.raises(ValueError, match=r"SIMTOWN\.json: the export there was made with"):
        export_nuplan(CONFIG, nuplan_root, pseudolabels=False)


def test_queryocc_sim_format_flag_writes_the_export(tmp_path: Path) -> None:
    from simtown.cli import main as sim_main

    args = ["--format", "nuplan", "--out", str(tmp_path), "--scenes", "1", "--frames", "1"]
    args += ["--val-scenes", "0", "--image-size", "64", "36", "--lidar-azimuth-steps", "64"]
    assert sim_main([*args, "--sweeps-per-keyframe", "1"]) == 0
    index = build_nuplan_index(tmp_path / "splits" / "trainval", tmp_path / "sensor_blobs")
    assert len(index.keyframes) == 1
    assert (index.keyframes[0].cameras[0].width_px, index.keyframes[0].cameras[0].height_px) == (
        64,
        36,
    )
    assert sim_main([*args, "--sweeps-per-keyframe", "2"]) == 2  # other parameters: refused
