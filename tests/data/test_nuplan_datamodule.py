"""nuPlan datamodule on a fixture log database built with the real nuPlan schema.

The tables and columns are those of nuplan-devkit's ORM (``nuplan/database/nuplan_db_orm``:
``HexLen8`` tokens as 8-byte BLOBs, pickled ``translation``/``rotation``/``intrinsic``/
``distortion``), filled with a small drive: the ego moves along x at 5 m/s, 8 cameras with 90 deg
fields of view look around the car, 3 lidar_pc rows at 20 Hz see a ring of walls and the ground.
"""

from __future__ import annotations

import math
import pickle
import shutil
import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from pyquaternion import Quaternion

from queryocc_pl.data import QueryOccSample, collate_samples
from queryocc_pl.data.nuplan_datamodule import NuPlanDataModule
from queryocc_pl.data.nuplan_dataset import NuPlanDataset, NuPlanSampleConfig, read_nuplan_lidar
from queryocc_pl.data.nuplan_db import NUPLAN_CAMERAS, UnsafePickleError, build_nuplan_index
from queryocc_pl.geometry import project, se3_apply, se3_inverse
from queryocc_pl.supervision.config import SupervisionConfig

LOG = "2021.05.12.22.00.38_veh-35_01008_01518"
LIDAR_US = (1_620_857_000_000_000, 1_620_857_000_050_000, 1_620_857_000_100_000)
IMAGE_US = (1_620_857_000_005_000, 1_620_857_000_105_000)  # 10 Hz, 5 ms after the lidar
SPEED_M_S = 5.0
W_PX, H_PX = 320, 180
CAMERA_YAW_DEG = {
    "CAM_F0": 0,
    "CAM_L0": 45,
    "CAM_L1": 90,
    "CAM_L2": 135,
    "CAM_B0": 180,
    "CAM_R2": -135,
    "CAM_R1": -90,
    "CAM_R0": -45,
}
LIDAR_HEIGHT_M = 1.8

_SCHEMA = """
CREATE TABLE log (token BLOB(8) PRIMARY KEY, vehicle_name VARCHAR(64), date VARCHAR(64), timestamp INTEGER,
    logfile VARCHAR(64), location VARCHAR(64), map_version VARCHAR(64));
CREATE TABLE ego_pose (token BLOB(8) PRIMARY KEY, timestamp INTEGER, x FLOAT, y FLOAT, z FLOAT,
    qw FLOAT, qx FLOAT, qy FLOAT, qz FLOAT, vx FLOAT, vy FLOAT, vz FLOAT, acceleration_x FLOAT,
    acceleration_y FLOAT, acceleration_z FLOAT, angular_rate_x FLOAT, angular_rate_y FLOAT,
    angular_rate_z FLOAT, epsg INTEGER, log_token BLOB(8) NOT NULL REFERENCES log(token));
CREATE TABLE camera (token BLOB(8) PRIMARY KEY, log_token BLOB(8) NOT NULL REFERENCES log(token),
    channel VARCHAR(64), model VARCHAR(64), translation BLOB, rotation BLOB, intrinsic BLOB,
    distortion BLOB, width INTEGER, height INTEGER);
CREATE TABLE image (token BLOB(8) PRIMARY KEY, next_token BLOB(8) REFERENCES image(token),
    prev_token BLOB(8) REFERENCES image(token), ego_pose_token BLOB(8) NOT NULL REFERENCES ego_pose(token),
    camera_token BLOB(8) NOT NULL REFERENCES camera(token), filename_jpg VARCHAR(128), timestamp INTEGER);
CREATE TABLE lidar (token BLOB(8) PRIMARY KEY, log_token BLOB(8) NOT NULL REFERENCES log(token),
    channel VARCHAR(64), model VARCHAR(64), translation BLOB, rotation BLOB);
CREATE TABLE scene (token BLOB(8) PRIMARY KEY, log_token BLOB(8) NOT NULL REFERENCES log(token),
    name TEXT, goal_ego_pose_token BLOB(8) REFERENCES ego_pose(token), roadblock_ids TEXT);
CREATE TABLE lidar_pc (token BLOB(8) PRIMARY KEY, next_token BLOB(8) REFERENCES lidar_pc(token),
    prev_token BLOB(8) REFERENCES lidar_pc(token), ego_pose_token BLOB(8) NOT NULL REFERENCES ego_pose(token),
    lidar_token BLOB(8) NOT NULL REFERENCES lidar(token), scene_token BLOB(8) NOT NULL REFERENCES scene(token),
    filename VARCHAR(128), timestamp INTEGER);
"""


def _token(kind: int, i: int) -> bytes:
    return bytes([kind, 0, 0, 0, 0, 0, 0, i])


def _ego_pose_row(token: bytes, timestamp_us: int, log_token: bytes) -> tuple:
    x = 664_430.0 + SPEED_M_S * (timestamp_us - LIDAR_US[0]) * 1e-6  # UTM-like kilometres
    q = Quaternion(axis=[0, 0, 1], angle=0.3)
    return (
        token,
        timestamp_us,
        x,
        3_996_000.0,
        600.0,
        q.w,
        q.x,
        q.y,
        q.z,
        SPEED_M_S,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        32611,
        log_token,
    )


def _camera_rotation(yaw_deg: float) -> np.ndarray:
    """ego_R_cam for a level camera (z forward, x right, y down) looking along ``yaw_deg``."""
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    yaw = math.radians(yaw_deg)
    rz = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    )
    return rz @ base


def _make_scene_points() -> np.ndarray:
    """Structured PCD points in the lidar frame: ground ring plus a ring of 2.5 m walls at 12 m."""
    az = np.radians(np.arange(0, 360, 0.5))
    ground = [
        np.stack([r * np.cos(az), r * np.sin(az), np.full_like(az, -LIDAR_HEIGHT_M)], 1)
        for r in (4, 6, 8, 10)
    ]
    walls = [
        np.stack([12 * np.cos(az), 12 * np.sin(az), np.full_like(az, z - LIDAR_HEIGHT_M)], 1)
        for z in (0.5, 1.5, 2.5)
    ]
    xyz = np.concatenate(ground + walls).astype(np.float32)
    dtype = np.dtype([(f, "<f4") for f in ("x", "y", "z", "intensity", "ring", "lidar_info")])
    out = np.zeros(len(xyz), dtype=dtype)
    out["x"], out["y"], out["z"] = xyz.T
    out["intensity"] = 7.0
    return out


def _write_pcd(path: Path, points: np.ndarray) -> None:
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity ring lidar_info\n"
        "SIZE 4 4 4 4 4 4\nTYPE F F F F F F\nCOUNT 1 1 1 1 1 1\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA binary\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header.encode() + points.tobytes())


def _make_nuplan_root(root: Path, intrinsic_blob: bytes | None = None) -> Path:
    """A nuPlan root with ``splits/mini/<LOG>.db`` and its ``sensor_blobs``."""
    db_path = root / "splits" / "mini" / f"{LOG}.db"
    db_path.parent.mkdir(parents=True)
    blobs = root / "sensor_blobs"
    con = sqlite3.connect(db_path)
    con.executescript(_SCHEMA)
    log_token, lidar_token, scene_token = _token(1, 1), _token(2, 1), _token(3, 1)
    con.execute(
        "INSERT INTO log VALUES (?,?,?,?,?,?,?)",
        (log_token, "veh-35", "2021-05-12", LIDAR_US[0], LOG, "las_vegas", "us-nv-las-vegas-strip"),
    )
    con.execute(
        "INSERT INTO lidar VALUES (?,?,?,?,?,?)",
        (
            lidar_token,
            log_token,
            "MergedPointCloud",
            "merged",
            pickle.dumps(np.array([0.0, 0.0, LIDAR_HEIGHT_M])),
            pickle.dumps(np.array([1.0, 0, 0, 0])),
        ),
    )
    con.execute(
        "INSERT INTO scene VALUES (?,?,?,?,?)", (scene_token, log_token, "scene-0001", None, "")
    )
    k = np.array(
        [[W_PX / 2, 0.0, W_PX / 2], [0.0, W_PX / 2, H_PX / 2], [0.0, 0.0, 1.0]]
    )  # 90 deg wide
    jpg = cv2.imencode(".jpg", np.full((H_PX, W_PX, 3), 90, np.uint8))[1].tobytes()
    pose_i = 0
    for c, channel in enumerate(NUPLAN_CAMERAS):
        cam_token = _token(4, c)
        rotation = Quaternion(matrix=_camera_rotation(CAMERA_YAW_DEG[channel]))
        con.execute(
            "INSERT INTO camera VALUES (?,?,?,?,?,?,?,?,?,?)",
            (
                cam_token,
                log_token,
                channel,
                "camera",
                pickle.dumps(np.array([1.0, 0.0, 1.6])),
                pickle.dumps(np.array(rotation.elements)),
                intrinsic_blob if intrinsic_blob is not None and c == 2 else pickle.dumps(k),
                pickle.dumps([-0.3, 0.1, 0.0, 0.0, 0.0], protocol=pickle.HIGHEST_PROTOCOL),
                W_PX,
                H_PX,
            ),
        )
        for i, t in enumerate(IMAGE_US):
            pose_token = _token(5, pose_i)
            pose_i += 1
            con.execute(
                f"INSERT INTO ego_pose VALUES ({','.join('?' * 20)})",
                _ego_pose_row(pose_token, t + 100 * c, log_token),
            )
            filename = f"{LOG}/{channel}/{c:02d}{i:02d}{0:012d}.jpg"
            con.execute(
                "INSERT INTO image VALUES (?,?,?,?,?,?,?)",
                (_token(6, 10 * c + i), None, None, pose_token, cam_token, filename, t + 100 * c),
            )
            (blobs / filename).parent.mkdir(parents=True, exist_ok=True)
            (blobs / filename).write_bytes(jpg)
    points = _make_scene_points()
    for i, t in enumerate(LIDAR_US):
        pose_token = _token(7, i)
        con.execute(
            f"INSERT INTO ego_pose VALUES ({','.join('?' * 20)})",
            _ego_pose_row(pose_token, t, log_token),
        )
        filename = f"{LOG}/MergedPointCloud/{i:016x}.pcd"
        con.execute(
            "INSERT INTO lidar_pc VALUES (?,?,?,?,?,?,?,?)",
            (_token(8, i), None, None, pose_token, lidar_token, scene_token, filename, t),
        )
        _write_pcd(blobs / filename, points)
    con.commit()
    con.close()
    return root


@pytest.fixture(scope="module")
def nuplan_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _make_nuplan_root(tmp_path_factory.mktemp("nuplan"))


def _index(root: Path, **kw):
    return build_nuplan_index(root / "splits" / "mini", root / "sensor_blobs", **kw)


def _config() -> NuPlanSampleConfig:
    sup = SupervisionConfig(source="lidar", offsets=(0,), n_queries=4096, points_per_frame=5000)
    return NuPlanSampleConfig(image_hw=(224, 704), supervision=sup)


def _make_six_camera_sample(q: int = 4096) -> QueryOccSample:
    return QueryOccSample(
        images=torch.zeros(6, 3, 224, 704),
        intrinsics=torch.eye(3).expand(6, 3, 3).clone(),
        ego_SE3_cam=torch.eye(4).expand(6, 4, 4).clone(),
        cam_time_s=torch.zeros(6),
        queries=torch.zeros(q, 4),
        occ=torch.zeros(q),
        sem=torch.full((q,), -1, dtype=torch.int64),
        depth=torch.zeros(6, 14, 44),
        dataset="nuscenes",
        token="nusc-token",
    )


def test_index_reads_the_real_schema(nuplan_root: Path) -> None:
    index = _index(nuplan_root, keyframe_hz=20.0)
    assert [k.token for k in index.keyframes] == [_token(8, i).hex() for i in range(3)]
    assert index.keyframes[0].token == "0800000000000000"
    assert index.neighbour(0, 2) == 2
    assert index.neighbour(2, 1) is None
    key = index.keyframes[1]
    assert [c.channel for c in key.cameras] == list(NUPLAN_CAMERAS)
    # lidar at 50 ms: the nearest image of each camera is the one at 5 ms (+0.1 ms per camera)
    assert [c.timestamp_us for c in key.cameras] == [IMAGE_US[0] + 100 * c for c in range(8)]
    assert key.cameras[3].filename == f"{LOG}/CAM_R2/0300000000000000.jpg"
    np.testing.assert_allclose(key.cameras[0].intrinsics, [[160, 0, 160], [0, 160, 90], [0, 0, 1]])
    np.testing.assert_allclose(key.cameras[0].ego_SE3_cam[:3, :3], _camera_rotation(0), atol=1e-12)
    # each camera's pose is the ego pose of its own image (the ego moved 22.5 cm since)
    assert key.cameras[0].world_SE3_ego[0, 3] - key.global_SE3_ego[0, 3] == pytest.approx(-0.225)
    assert index.ego_SE3_lidar[LOG][2, 3] == pytest.approx(LIDAR_HEIGHT_M)
    # 10 Hz keeps every second lidar_pc
    assert [k.timestamp_us for k in _index(nuplan_root, keyframe_hz=10.0).keyframes] == [
        LIDAR_US[0],
        LIDAR_US[2],
    ]


def test_sample_has_eight_cameras_balanced_queries_and_lidar_in_the_images(
    nuplan_root: Path,
) -> None:
    index = _index(nuplan_root, keyframe_hz=20.0)
    dataset = NuPlanDataset(index, _config())
    sample = dataset[0]
    assert sample.dataset == "nuplan"
    assert sample.token == "0800000000000000"
    assert sample.images.shape == (8, 3, 224, 704)
    assert sample.queries.shape == (4096, 4)
    assert sample.occ.sum().item() == 2048
    assert (sample.sem == -1).all()
    np.testing.assert_allclose(
        sample.cam_time_s.numpy(), [0.005 + 1e-4 * c for c in range(8)], atol=1e-6
    )
    for cam in range(8):
        valid = sample.depth[cam] > 0
        assert valid.any(), NUPLAN_CAMERAS[cam]
        assert sample.depth[cam][valid].min() > 0.5
        assert sample.depth[cam][valid].max() < 13.1
    # the points land inside every (full-size) image with positive depth, walls at ~12 m
    key = index.keyframes[0]
    frame = dataset._frame(key, key, np.linalg.inv(key.global_SE3_ego))
    assert frame.lidar_points.shape[0] == len(_make_scene_points())
    np.testing.assert_allclose(frame.lidar_origin.numpy(), [0, 0, LIDAR_HEIGHT_M], atol=1e-5)
    assert float(frame.lidar_points[:, 2].min()) == pytest.approx(
        0.0, abs=1e-4
    )  # ground at ego z = 0
    for c in range(8):
        uv, depth = project(
            se3_apply(se3_inverse(frame.ego_SE3_cam[c]), frame.lidar_points), frame.intrinsics[c]
        )
        inside = (
            (depth > 0.1)
            & (uv[:, 0] >= 0)
            & (uv[:, 0] < W_PX)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < H_PX)
        )
        assert inside.sum() > 300, NUPLAN_CAMERAS[c]
        wall = inside & (frame.lidar_points[:, 2] > 0.4)
        # the 12 m wall seen from a camera 1 m off the lidar: z-depth 7.76 m at the 45 deg edge of
        # the side cameras, at most 13 m straight behind
        assert float(depth[wall].min()) > 7.7
        assert float(depth[wall].max()) < 13.1
    batch = collate_samples([sample, _make_six_camera_sample()])
    assert batch.images.shape == (2, 8, 3, 224, 704)
    assert batch.camera_mask.sum(dim=1).tolist() == [8, 6]


def test_datamodule_with_a_navsim_log_list(nuplan_root: Path, tmp_path: Path) -> None:
    navtrain = tmp_path / "navtrain.yaml"
    navtrain.write_text(f"log_names:\n  - '{LOG}'\n")
    sup = SupervisionConfig(
        source="lidar", offsets=(-1, 0, 1), n_queries=2048, points_per_frame=2000
    )
    dm = NuPlanDataModule(
        str(nuplan_root),
        train_db_dir="splits/mini",
        val_db_dir="splits/mini",
        train_logs=str(navtrain),
        keyframe_hz=10.0,
        supervision=sup,
        batch_size=2,
        num_workers=0,
        pin_memory=False,
    )
    dm.setup("fit")
    assert len(dm.train_set) == 2
    batch = next(iter(dm.train_dataloader()))
    assert batch.images.shape == (2, 8, 3, 224, 704)
    assert batch.dataset == ["nuplan", "nuplan"]
    assert batch.occ.sum().item() == 2048
    # the window reaches the neighbouring keyframe 0.1 s away
    times = batch.queries[..., 3].unique()
    torch.testing.assert_close(times, torch.tensor([-0.1, 0.0, 0.1]), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="no_such_log"):
        NuPlanDataModule(
            str(nuplan_root), train_db_dir="splits/mini", train_logs=["no_such_log"]
        ).setup("fit")
    with pytest.raises(FileNotFoundError, match="log database folder not found"):
        NuPlanDataModule(str(nuplan_root), train_db_dir="splits/trainval").setup("fit")


def test_a_malicious_pickle_in_the_database_is_refused(tmp_path: Path) -> None:
    class Evil:
        def __reduce__(self):
            import os

            return (os.system, (f"touch {tmp_path / 'ran'}",))

    root = _make_nuplan_root(tmp_path / "evil", intrinsic_blob=pickle.dumps(Evil()))
    with pytest.raises(
        UnsafePickleError,
        match=r"table 'camera', column 'intrinsic', token 0400000000000002: the pickle references (posix|os)\.system",
    ):
        _index(root)
    assert not (tmp_path / "ran").exists()


def test_bad_poses_and_missing_files_are_clear_errors(nuplan_root: Path, tmp_path: Path) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(nuplan_root, broken)
    con = sqlite3.connect(broken / "splits" / "mini" / f"{LOG}.db")
    con.execute("UPDATE ego_pose SET qw = NULL WHERE token = ?", (_token(7, 1),))
    con.commit()
    con.close()
    with pytest.raises(
        ValueError,
        match=r"lidar_pc.*NULL ego_pose for token\(s\) \['0700000000000001 \(of 0800000000000001\)'\]",
    ):
        _index(broken)
    index = _index(nuplan_root, keyframe_hz=20.0)
    moved = tmp_path / "moved"
    shutil.copytree(nuplan_root / "sensor_blobs", moved)
    (moved / index.keyframes[0].lidar_filename).unlink()
    index.sensor_root = str(moved)
    with pytest.raises(FileNotFoundError, match=r"MergedPointCloud/0000000000000000.pcd"):
        NuPlanDataset(index, _config())[0]
    assert (
        read_nuplan_lidar(nuplan_root / "sensor_blobs" / index.keyframes[1].lidar_filename).shape[1]
        == 3
    )


@pytest.mark.parametrize(
    ("update", "value", "token", "where"),
    [
        # CAM_F0's (0.5, -0.5, 0.5, -0.5) with its first component zeroed: norm 0.866
        (
            "UPDATE camera SET rotation = ? WHERE token = ?",
            pickle.dumps(np.array([0.0, -0.5, 0.5, -0.5])),
            _token(4, 0),
            rf"nuPlan {LOG}.db table 'camera', column 'rotation', token 0400000000000000",
        ),
        # the ego pose of the second lidar_pc without its yaw component qz (sin 0.15): 0.988
        (
            "UPDATE ego_pose SET qz = ? WHERE token = ?",
            0.0,
            _token(7, 1),
            rf"nuPlan {LOG}.db table 'lidar_pc' ego_pose 0700000000000001",
        ),
    ],
    ids=["camera", "ego_pose"],
)
def test_a_quaternion_with_a_zeroed_component_is_refused(
    nuplan_root: Path, tmp_path: Path, update: str, value: object, token: bytes, where: str
) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(nuplan_root, broken)
    con = sqlite3.connect(broken / "splits" / "mini" / f"{LOG}.db")
    con.execute(update, (value, token))
    con.commit()
    con.close()
    # before: any norm in (0.5, 1.5) was normalised into a wrong rotation
    with pytest.raises(ValueError, match=rf"{where}: rotation quaternion .* has norm 0\.(866|988)"):
        _index(broken)
