"""simtown -> AV2 Sensor layout: real schemas, loads through AV2DataModule, geometry consistent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.feather as feather
import pytest
import torch

from queryocc_pl.data.av2_datamodule import AV2DataModule
from queryocc_pl.data.av2_dataset import read_av2_sweep
from queryocc_pl.data.av2_index import AV2_RING_CAMERAS, build_av2_index
from queryocc_pl.geometry import project, se3_apply, se3_inverse
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.supervision.config import SupervisionConfig
from simtown.config import SimConfig
from simtown.export_av2 import av2_log_id, export_av2

REAL_LOG = (
    Path(__file__).parents[1] / "data" / "av2-sensor" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
)
CONFIG = SimConfig(
    scenes=1, frames=2, seed=5, image_width=160, image_height=90, val_scenes=0,
    lidar_azimuth_steps=256,
)  # fmt: skip


@pytest.fixture(scope="module")
def av2_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_av2(CONFIG, tmp_path_factory.mktemp("simtown-av2"), pseudolabels=True)


def _schema(path: Path) -> list[tuple[str, str]]:
    return [(f.name, str(f.type)) for f in feather.read_table(path).schema]


def test_files_have_the_real_av2_columns_and_dtypes(av2_root: Path) -> None:
    log_dir = av2_root / "train" / av2_log_id(CONFIG, 0)
    assert log_dir.is_dir()
    for rel in (
        "calibration/intrinsics.feather",
        "calibration/egovehicle_SE3_sensor.feather",
        "city_SE3_egovehicle.feather",
    ):
        assert _schema(log_dir / rel) == _schema(REAL_LOG / rel), rel
    sweeps = sorted((log_dir / "sensors" / "lidar").glob("*.feather"))
    assert _schema(sweeps[0]) == _schema(next((REAL_LOG / "sensors" / "lidar").glob("*.feather")))
    # 10 Hz sweeps over the 0.5 s between the two keyframes: 6, 100 ms apart
    times_ns = [int(p.stem) for p in sweeps]
    assert len(times_ns) == 6
    assert set(np.diff(times_ns).tolist()) == {100_000_000}
    for cam in AV2_RING_CAMERAS:  # images at the two keyframes only
        assert len(list((log_dir / "sensors" / "cameras" / cam).glob("*.jpg"))) == 2
    _, laser = read_av2_sweep(sweeps[0])
    assert set(np.unique(laser).tolist()) == {0, 1}  # both lidars in the merged sweep


def test_loads_through_the_av2_datamodule_unchanged(av2_root: Path) -> None:
    index = build_av2_index(av2_root, "train")  # default 2 Hz keyframes
    assert len(index.keyframes) == 2
    key = index.keyframes[0]
    assert [c.channel for c in key.cameras] == list(AV2_RING_CAMERAS)
    assert (key.cameras[0].width_px, key.cameras[0].height_px) == (121, 160)  # portrait
    assert (key.cameras[1].width_px, key.cameras[1].height_px) == (160, 121)
    assert index.ego_SE3_lidars[key.log_id][:, 2, 3] == pytest.approx([1.64042, 1.5254962])
    sup = SupervisionConfig(source="lidar", offsets=(0, 1), n_queries=2048, points_per_frame=1500)
    dm = AV2DataModule(str(av2_root), val_split="train", image_size=(96, 256), supervision=sup)
    dm.setup("fit")
    sample = dm.train_set[0]
    assert sample.images.shape == (7, 3, 96, 256)
    assert sample.occ.sum().item() == 1024
    assert torch.isclose(sample.queries[:, 3].unique(), torch.tensor([0.0, 0.5])).all()
    for cam in range(7):  # lidar depth targets in every ring camera
        assert (sample.depth[cam] > 0).float().mean() > 0.5, AV2_RING_CAMERAS[cam]
    # the rendered pseudo-labels were found in the cache: lidar points take their semantics
    assert (sample.sem[sample.occ == 1] >= 0).float().mean() > 0.8


def test_lidar_agrees_with_the_rendered_depth_of_every_camera(av2_root: Path) -> None:
    """Extrinsics, intrinsics, poses and timestamps as written put lidar returns on the images."""
    index = build_av2_index(av2_root, "train")
    key = index.keyframes[0]
    points, _ = read_av2_sweep(av2_root / key.lidar_filename)
    cache = PseudoLabelCache(av2_root / "pseudolabels")
    city_SE3_sweep = torch.from_numpy(key.city_SE3_ego)
    for cam in key.cameras:
        depth_map = cache.read_depth(cam.filename).astype(np.float32)
        cam_SE3_sweep = (
            se3_inverse(torch.from_numpy(cam.world_SE3_ego @ cam.ego_SE3_cam)) @ city_SE3_sweep
        )
        uv, z = project(
            se3_apply(cam_SE3_sweep.float(), torch.from_numpy(points)),
            torch.from_numpy(cam.intrinsics).float(),
        )
        u, v = uv[:, 0].floor().long(), uv[:, 1].floor().long()
        inside = (z > 1) & (u >= 0) & (u < cam.width_px) & (v >= 0) & (v < cam.height_px)
        rendered = torch.from_numpy(depth_map)[v[inside], u[inside]]
        close = (rendered - z[inside]).abs() < 0.05 * z[inside] + 0.1
        assert inside.sum() > 300, cam.channel
        assert close.float().mean() > 0.8, (cam.channel, close.float().mean())


def test_rerun_is_a_no_op_and_other_parameters_are_refused(av2_root: Path) -> None:
    manifest = av2_root / "SIMTOWN.json"
    before = manifest.stat().st_mtime_ns
    export_av2(CONFIG, av2_root, pseudolabels=True)
    assert manifest.stat().st_mtime_ns == before
    with pytest.raises(ValueError, match=r"SIMTOWN\.json: the export there was made with"):
        export_av2(CONFIG, av2_root, sweeps_per_keyframe=1, pseudolabels=True)
