"""The nuScenes datamodule on the real one-keyframe v1.0-mini excerpt (tests/data/nuscenes-mini-1sample)."""

from pathlib import Path

import numpy as np
import pytest
import torch

from queryocc_pl.data import collate_samples
from queryocc_pl.data.nuscenes_dataset import (
    NuScenesDataset,
    NuScenesSampleConfig,
    read_nuscenes_lidar,
)
from queryocc_pl.data.nuscenes_index import build_nuscenes_index, load_nuscenes
from queryocc_pl.geometry import project, se3_apply, se3_inverse
from queryocc_pl.supervision.config import SupervisionConfig

ROOT = Path(__file__).parent / "nuscenes-mini-1sample"
TOKEN = "ca9a282c9e77460f8360f564131a8af5"


@pytest.fixture(scope="module")
def index():
    nusc = load_nuscenes(ROOT, "v1.0-mini")
    return build_nuscenes_index(nusc, ["scene-0061"])


def _lidar_config(**kw) -> NuScenesSampleConfig:
    sup = SupervisionConfig(
        source="lidar", offsets=(0,), points_per_frame=20_000, n_queries=4096, use_semantics=False
    )
    return NuScenesSampleConfig(image_hw=(224, 704), supervision=sup, **kw)


def test_devkit_loads_and_index_has_the_keyframe(index) -> None:
    assert [k.token for k in index.keyframes] == [TOKEN]
    key = index.keyframes[0]
    assert next(c.channel for c in key.cameras) == "CAM_FRONT"
    assert key.cameras[0].width_px == 1600
    assert key.cameras[0].height_px == 900
    # LIDAR_TOP of nuScenes sits ~1.84 m above the ego origin
    assert key.ego_SE3_lidar[2, 3] == pytest.approx(1.84023)


def test_projected_lidar_lands_inside_the_images_with_positive_depth(index) -> None:
    key = index.keyframes[0]
    points_lidar = torch.from_numpy(read_nuscenes_lidar(ROOT / key.lidar_filename)).double()
    assert points_lidar.shape[0] > 30_000
    t0_inv = np.linalg.inv(key.global_SE3_ego)
    points_ego = se3_apply(torch.from_numpy(key.ego_SE3_lidar), points_lidar)
    for cam in key.cameras:
        ego_SE3_cam = torch.from_numpy(t0_inv @ cam.world_SE3_ego @ cam.ego_SE3_cam)
        uv, depth = project(
            se3_apply(se3_inverse(ego_SE3_cam), points_ego), torch.from_numpy(cam.intrinsics)
        )
        visible = (
            (depth > 1.0) & (uv[:, 0] >= 0) & (uv[:, 0] < 1600) & (uv[:, 1] >= 0) & (uv[:, 1] < 900)
        )
        # every camera sees thousands of lidar returns, and the ground (z ~ 0) lies in the lower half
        assert visible.sum() > 1000, cam.channel
        ground = visible & (points_ego[:, 2].abs() < 0.3)
        assert uv[ground, 1].median() > 450, cam.channel


def test_sample_is_built_with_the_unified_batch(index) -> None:
    dataset = NuScenesDataset(index, _lidar_config())
    sample = dataset[0]
    assert sample.images.shape == (6, 3, 224, 704)
    assert sample.token == TOKEN
    assert sample.queries.shape == (4096, 4)
    assert sample.occ.sum().item() == 2048
    # the depth targets come from lidar projected into the cropped input images
    assert sample.depth.shape == (6, 14, 44)
    valid = sample.depth > 0
    assert valid.float().mean() > 0.2
    assert sample.depth[valid].min() >= 0.5
    assert sample.depth[valid].max() < 120
    # t0 is the lidar timestamp; the cameras fire within ~50 ms of it
    assert sample.cam_time_s.abs().max() < 0.06
    # a lidar-only query set has no semantic targets (no pseudo-labels here): masked, not faked
    assert (sample.sem == -1).all()
    assert torch.equal(dataset[0].queries, sample.queries)  # seeded per (seed, epoch, index)
    assert not torch.equal(dataset[(0, 1)].queries, sample.queries)
    batch = collate_samples([sample, sample])
    assert batch.images.shape == (2, 6, 3, 224, 704)


def test_missing_image_names_the_file(index, tmp_path) -> None:
    import shutil

    root = tmp_path / "nusc"
    shutil.copytree(ROOT, root)
    key = index.keyframes[0]
    (root / key.cameras[2].filename).unlink()
    broken = build_nuscenes_index(load_nuscenes(root, "v1.0-mini"), ["scene-0061"])
    with pytest.raises(OSError, match="CAM_FRONT_LEFT"):
        NuScenesDataset(broken, _lidar_config())[0]


def test_wrong_version_or_dataroot_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match=r"v1\.0-trainval"):
        load_nuscenes(ROOT, "v1.0-trainval")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_nuscenes(tmp_path / "nowhere", "v1.0-mini")
    with pytest.raises(ValueError, match="scene-9999"):
        build_nuscenes_index(load_nuscenes(ROOT, "v1.0-mini"), ["scene-9999"])


def _make_root_with_rotation(tmp_path, table: str, token: str, scale_or_zero: float | None):
    """A copy of the excerpt whose ``table`` record ``token`` has its largest quaternion
    component zeroed (``None``) or its quaternion scaled by ``scale_or_zero``."""
    import json
    import shutil

    root = tmp_path / "nusc"
    shutil.copytree(ROOT, root)
    path = root / "v1.0-mini" / f"{table}.json"
    records = json.loads(path.read_text())
    (record,) = [r for r in records if r["token"] == token]
    rotation = np.asarray(record["rotation"])
    if scale_or_zero is None:
        rotation[np.abs(rotation).argmax()] = 0.0
    else:
        rotation *= scale_or_zero
    record["rotation"] = rotation.tolist()
    path.write_text(json.dumps(records))
    return root, path


@pytest.mark.parametrize(
    ("table", "token", "norm"),
    [
        ("calibrated_sensor", "1d31c729b073425e8e0202c5c6e66ee1", "0.86"),  # CAM_FRONT
        ("ego_pose", "9d9bf11fb0e144c8b446d54a8a00184f", "0.57"),  # LIDAR_TOP at the keyframe
    ],
)
def test_a_quaternion_with_a_zeroed_component_is_refused(tmp_path, table, token, norm) -> None:
    root, path = _make_root_with_rotation(tmp_path, table, token, None)
    # before: any norm in (0.5, 1.5) was normalised into a wrong rotation
    with pytest.raises(ValueError, match=rf"{table} {token} in {path}\): rotation quaternion") as e:
        build_nuscenes_index(load_nuscenes(root, "v1.0-mini"), ["scene-0061"])
    assert f"has norm {norm}" in str(e.value)
    assert "refused, not normalised" in str(e.value)


def test_a_quaternion_within_the_tolerance_loads_normalised(index, tmp_path) -> None:
    root, _ = _make_root_with_rotation(
        tmp_path, "calibrated_sensor", "1d31c729b073425e8e0202c5c6e66ee1", 1.0 + 5e-5
    )
    loaded = build_nuscenes_index(load_nuscenes(root, "v1.0-mini"), ["scene-0061"])
    (front,) = [c for c in loaded.keyframes[0].cameras if c.channel == "CAM_FRONT"]
    (reference,) = [c for c in index.keyframes[0].cameras if c.channel == "CAM_FRONT"]
    np.testing.assert_allclose(front.ego_SE3_cam, reference.ego_SE3_cam, rtol=0, atol=1e-12)
