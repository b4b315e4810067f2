"""AV2 datamodule on the real AV2 log excerpt (tests/data/av2-sensor) plus placeholder images.

The excerpt has real calibration, poses and two real lidar sweeps but no images, so the fixture
writes placeholder JPEGs of the real sizes at ``sensors/cameras/<cam>/<timestamp_ns>.jpg``, a few
milliseconds from each sweep, plus a decoy further away that must not be picked.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from av2.utils.io import read_ego_SE3_sensor, read_feather

from queryocc_pl.data import QueryOccSample, collate_samples
from queryocc_pl.data.av2_datamodule import AV2DataModule
from queryocc_pl.data.av2_dataset import (
    AV2Dataset,
    AV2SampleConfig,
    horizon_resize_crop,
    read_av2_sweep,
)
from queryocc_pl.data.av2_index import (
    AV2_RING_CAMERAS,
    build_av2_index,
    interpolate_pose,
    read_city_poses,
)
from queryocc_pl.geometry import project, se3_apply, se3_inverse
from queryocc_pl.supervision.config import SupervisionConfig

EXCERPT = Path(__file__).parent / "av2-sensor"
LOG = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
SWEEPS_NS = (315966265259836000, 315966265360032000)
IMAGE_OFFSET_NS = 4_000_000  # images 4 ms (+ 0.5 ms per camera) after each sweep
DECOY_OFFSET_NS = 14_000_000  # within the 16.7 ms window but further than the real image


def _make_av2_root(root: Path) -> Path:
    """Copy the excerpt to ``<root>/val/<log>`` and write placeholder ring-camera JPEGs."""
    log_dir = root / "val" / LOG
    shutil.copytree(EXCERPT / LOG, log_dir)
    for c, cam in enumerate(AV2_RING_CAMERAS):
        portrait = cam == "ring_front_center"
        h, w = (2048, 1550) if portrait else (1550, 2048)
        image = np.full((h, w, 3), 40 + 25 * c, dtype=np.uint8)
        image[h // 2 :, :, 1] = 200  # a lower half that survives the crop
        ok, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 50])
        assert ok
        folder = log_dir / "sensors" / "cameras" / cam
        folder.mkdir(parents=True)
        for sweep in SWEEPS_NS:
            for offset in (IMAGE_OFFSET_NS + 500_000 * c, DECOY_OFFSET_NS):
                (folder / f"{sweep + offset}.jpg").write_bytes(jpg.tobytes())
    return root


@pytest.fixture(scope="module")
def av2_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _make_av2_root(tmp_path_factory.mktemp("av2"))


def _config(**kw) -> AV2SampleConfig:
    sup = SupervisionConfig(
        source="lidar",
        offsets=kw.pop("offsets", (0,)),
        n_queries=4096,
        points_per_frame=5000,
        use_semantics=False,
    )
    return AV2SampleConfig(image_hw=(224, 704), supervision=sup, **kw)


def _make_nuscenes_like_sample(n_cams: int = 6, q: int = 4096) -> QueryOccSample:
    return QueryOccSample(
        images=torch.zeros(n_cams, 3, 224, 704),
        intrinsics=torch.eye(3).expand(n_cams, 3, 3).clone(),
        ego_SE3_cam=torch.eye(4).expand(n_cams, 4, 4).clone(),
        cam_time_s=torch.zeros(n_cams),
        queries=torch.zeros(q, 4),
        occ=torch.zeros(q),
        sem=torch.full((q,), -1, dtype=torch.int64),
        depth=torch.zeros(n_cams, 14, 44),
        dataset="nuscenes",
        token="nusc-token",
    )


def test_laser_number_tells_the_two_lidars_apart() -> None:
    """A beam keeps one elevation only when seen from the lidar that fired it."""
    points, lidar_id = read_av2_sweep(
        EXCERPT / LOG / "sensors" / "lidar" / f"{SWEEPS_NS[0]}.feather"
    )
    assert points.shape[0] > 90_000
    assert set(np.unique(lidar_id).tolist()) == {0, 1}
    extrinsics = {k: v.transform_matrix for k, v in read_ego_SE3_sensor(EXCERPT / LOG).items()}
    laser = read_feather(EXCERPT / LOG / "sensors" / "lidar" / f"{SWEEPS_NS[0]}.feather")[
        "laser_number"
    ].to_numpy()
    for own, other, beams in (
        ("up_lidar", "down_lidar", range(32)),
        ("down_lidar", "up_lidar", range(32, 64)),
    ):
        spread = {}
        for name in (own, other):
            pose = extrinsics[name]
            local = (points.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]
            elevation = np.degrees(np.arctan2(local[:, 2], np.linalg.norm(local[:, :2], axis=1)))
            spread[name] = np.mean([elevation[laser == b].std() for b in beams])
        assert spread[own] < 0.1 < spread[other], (own, spread)


def test_index_picks_the_nearest_image_and_poses_at_its_own_time(av2_root: Path) -> None:
    index = build_av2_index(av2_root, "val", keyframe_hz=10.0)
    assert [k.lidar_timestamp_ns for k in index.keyframes] == list(SWEEPS_NS)
    assert index.neighbour(0, 1) == 1
    assert index.neighbour(1, 1) is None
    key = index.keyframes[0]
    assert [c.channel for c in key.cameras] == list(AV2_RING_CAMERAS)
    front = key.cameras[0]
    assert (front.width_px, front.height_px) == (1550, 2048)
    assert (key.cameras[1].width_px, key.cameras[1].height_px) == (2048, 1550)
    for c, cam in enumerate(key.cameras):
        image_ns = SWEEPS_NS[0] + IMAGE_OFFSET_NS + 500_000 * c  # not the decoy
        assert cam.filename == f"val/{LOG}/sensors/cameras/{cam.channel}/{image_ns}.jpg"
        assert cam.timestamp_us == image_ns // 1000
    # the ego pose of a camera is interpolated at its own timestamp, not the sweep's
    times, poses = read_city_poses(av2_root / "val" / LOG)
    assert SWEEPS_NS[0] in set(times.tolist())
    np.testing.assert_allclose(key.city_SE3_ego, poses[times.tolist().index(SWEEPS_NS[0])])
    image_ns = SWEEPS_NS[0] + IMAGE_OFFSET_NS
    j = int(np.searchsorted(times, image_ns))
    w = (image_ns - times[j - 1]) / (times[j] - times[j - 1])
    expected = (1 - w) * poses[j - 1, :3, 3] + w * poses[j, :3, 3]  # plain linear reference
    np.testing.assert_allclose(front.world_SE3_ego[:3, 3], expected, atol=1e-9)
    assert (
        np.linalg.norm(front.world_SE3_ego[:3, 3] - key.city_SE3_ego[:3, 3]) > 1e-3
    )  # the car moved
    assert front.ego_SE3_cam[2, 3] == pytest.approx(1.397967, abs=1e-6)
    assert index.ego_SE3_lidars[LOG].shape == (2, 4, 4)
    assert index.ego_SE3_lidars[LOG][0, 2, 3] == pytest.approx(1.64042)
    assert index.ego_SE3_lidars[LOG][1, 2, 3] == pytest.approx(1.525496)
    # 2 Hz keeps every fifth sweep: only the first of the two
    assert [k.lidar_timestamp_ns for k in build_av2_index(av2_root, "val").keyframes] == [
        SWEEPS_NS[0]
    ]


def test_interpolate_pose_matches_a_plain_reference() -> None:
    times = np.array([0, 10_000_000], dtype=np.int64)
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, 3] = [1.0, 2.0, -4.0]
    yaw = np.pi / 2
    poses[1, :2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    mid = interpolate_pose(times, poses, 5_000_000, "test")
    np.testing.assert_allclose(mid[:3, 3], [0.5, 1.0, -2.0])
    half = np.pi / 4
    np.testing.assert_allclose(
        mid[:2, :2], [[np.cos(half), -np.sin(half)], [np.sin(half), np.cos(half)]], atol=1e-12
    )
    np.testing.assert_allclose(interpolate_pose(times, poses, 10_000_000, "test"), poses[1])
    assert interpolate_pose(times, poses, 40_000_000, "test")[0, 3] == 1.0  # nearest within 50 ms
    with pytest.raises(ValueError, match="no ego pose within 50 ms"):
        interpolate_pose(times, poses, 80_000_000, "test")


def test_horizon_crop_puts_the_principal_point_row_where_asked() -> None:
    landscape = horizon_resize_crop(2048, 1550, 768.25, 704, 224, 0.3)
    assert landscape.scale == pytest.approx(0.34375)
    assert (landscape.crop_left_px, landscape.crop_top_px) == (0, 197)
    portrait = horizon_resize_crop(1550, 2048, 1013.52, 704, 224, 0.3)
    assert portrait.scale == pytest.approx(704 / 1550)
    assert (portrait.crop_left_px, portrait.crop_top_px) == (0, 393)
    for crop, cy in ((landscape, 768.25), (portrait, 1013.52)):
        k = crop.intrinsics(torch.tensor([[1700.0, 0, 1000.0], [0, 1700.0, cy], [0, 0, 1]]))
        assert float(k[1, 2]) == pytest.approx(0.3 * 224, abs=0.5)
        assert crop.apply(
            np.zeros((1550, 2048) if crop is landscape else (2048, 1550), np.uint8)
        ).shape == (224, 704)
    # clamped to the image at the extremes
    assert horizon_resize_crop(2048, 1550, 768.25, 704, 224, 0.0).crop_top_px == 264
    assert horizon_resize_crop(2048, 1550, 10.0, 704, 224, 1.0).crop_top_px == 0
    assert horizon_resize_crop(2048, 1550, 1540.0, 704, 224, 0.0).crop_top_px == 533 - 224


def test_sample_has_seven_cameras_balanced_queries_and_lidar_in_the_images(av2_root: Path) -> None:
    index = build_av2_index(av2_root, "val", keyframe_hz=10.0)
    dataset = AV2Dataset(index, _config())
    sample = dataset[0]
    assert sample.dataset == "av2"
    assert sample.token == f"{LOG}/{SWEEPS_NS[0]}"
    assert sample.images.shape == (7, 3, 224, 704)
    assert sample.queries.shape == (4096, 4)
    assert sample.occ.sum().item() == 2048
    assert (sample.sem == -1).all()  # no semantic pseudo-labels: masked, not faked
    assert sample.cam_time_s.min() == pytest.approx(0.004, abs=1e-6)
    assert sample.cam_time_s.max() == pytest.approx(0.007, abs=1e-6)
    # every camera gets lidar depth targets in its cropped input image
    assert sample.depth.shape == (7, 14, 44)
    for cam in range(7):
        valid = sample.depth[cam] > 0
        assert valid.float().mean() > 0.05, AV2_RING_CAMERAS[cam]
        assert sample.depth[cam][valid].min() > 0.5
    # raw lidar projects into every full-size placeholder image with positive depth
    key = index.keyframes[0]
    frame = dataset._frame(key, key, np.linalg.inv(key.city_SE3_ego))
    for c, cam in enumerate(key.cameras):
        uv, depth = project(
            se3_apply(se3_inverse(frame.ego_SE3_cam[c]), frame.lidar_points), frame.intrinsics[c]
        )
        inside = (
            (depth > 1.0)
            & (uv[:, 0] >= 0)
            & (uv[:, 0] < cam.width_px)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < cam.height_px)
        )
        assert inside.sum() > 2000, cam.channel
    # each point's ray starts at its own lidar: two origins, 11.5 cm apart in height
    origins = torch.unique(frame.lidar_origin, dim=0)
    assert origins.shape == (2, 3)
    assert float(origins[:, 2].max() - origins[:, 2].min()) == pytest.approx(
        1.64042 - 1.525496, abs=1e-4
    )
    assert torch.equal(dataset[0].queries, sample.queries)  # seeded per (seed, epoch, index)
    assert not torch.equal(dataset[(0, 1)].queries, sample.queries)


def test_temporal_window_uses_the_next_sweep(av2_root: Path) -> None:
    index = build_av2_index(av2_root, "val", keyframe_hz=10.0)
    sample = AV2Dataset(index, _config(offsets=(0, 1)))[0]
    times = sample.queries[:, 3]
    near_next = (times - 0.1002).abs() < 1e-3
    assert near_next.any()
    assert (times.abs() < 1e-6).any()
    assert torch.isclose(times.unique(), torch.tensor([0.0, 0.100196]), atol=1e-5).all()


def test_collates_with_a_six_camera_sample(av2_root: Path) -> None:
    index = build_av2_index(av2_root, "val", keyframe_hz=10.0)
    av2 = AV2Dataset(index, _config())[1]
    batch = collate_samples([av2, _make_nuscenes_like_sample()])
    assert batch.images.shape == (2, 7, 3, 224, 704)
    assert batch.camera_mask.sum(dim=1).tolist() == [7, 6]
    assert batch.dataset == ["av2", "nuscenes"]
    assert torch.equal(batch.ego_SE3_cam[1, 6], torch.eye(4))


def test_datamodule_serves_batches(av2_root: Path) -> None:
    sup = SupervisionConfig(source="lidar", offsets=(0,), n_queries=2048, points_per_frame=3000)
    dm = AV2DataModule(
        str(av2_root),
        train_split="val",
        keyframe_hz=10.0,
        supervision=sup,
        batch_size=2,
        num_workers=0,
        pin_memory=False,
    )
    dm.setup("fit")
    assert len(dm.train_set) == 2
    assert len(dm.val_set) == 2
    batch = next(iter(dm.train_dataloader()))
    assert batch.images.shape == (2, 7, 3, 224, 704)
    assert batch.occ.sum().item() == 2 * 1024
    assert sorted(batch.token) == [f"{LOG}/{t}" for t in SWEEPS_NS]


def test_clear_errors(av2_root: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"split folder not found.*train"):
        build_av2_index(av2_root, "train")
    with pytest.raises(ValueError, match="not-a-log"):
        build_av2_index(av2_root, "val", log_ids=["not-a-log"])
    with pytest.raises(ValueError, match="keyframe_hz"):
        build_av2_index(av2_root, "val", keyframe_hz=3.0)
    # a NaN in the poses names the file
    broken = tmp_path / "broken"
    shutil.copytree(av2_root, broken)
    poses_file = broken / "val" / LOG / "city_SE3_egovehicle.feather"
    table = read_feather(poses_file)
    table.loc[3, "tx_m"] = float("nan")
    table.to_feather(poses_file)
    with pytest.raises(ValueError, match=r"city_SE3_egovehicle.feather: non-finite pose"):
        build_av2_index(broken, "val")
    # a missing image names itself when the sample is built
    index = build_av2_index(av2_root, "val", keyframe_hz=10.0)
    moved = tmp_path / "moved"
    shutil.copytree(av2_root, moved)
    (moved / index.keyframes[0].cameras[2].filename).unlink()
    index.root = str(moved)
    with pytest.raises(OSError, match="ring_side_right"):
        AV2Dataset(index, _config())[0]


@pytest.mark.parametrize(
    ("file", "row", "column", "name_column", "norm"),
    [
        # ring_front_center's qw 0.50 zeroed: norm 0.865, named by the sensor
        ("calibration/egovehicle_SE3_sensor.feather", 0, "qw", "sensor_name", "0.865"),
        # a pose's yaw component qz -0.24 zeroed: norm 0.970, named by its timestamp
        ("city_SE3_egovehicle.feather", 3, "qz", "timestamp_ns", "0.970"),
    ],
    ids=["calibration", "poses"],
)
def test_a_quaternion_with_a_zeroed_component_is_refused(
    av2_root: Path, tmp_path: Path, file: str, row: int, column: str, name_column: str, norm: str
) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(av2_root, broken)
    path = broken / "val" / LOG / file
    table = read_feather(path)
    table.loc[row, column] = 0.0
    table.to_feather(path)
    name = table[name_column].tolist()[row]  # a Python int or str, as the error lists it
    # before: any norm in (0.5, 1.5) was normalised into a wrong rotation
    with pytest.raises(ValueError, match=rf"{path}: 1 rotation quaternion\(s\) are not unit") as e:
        build_av2_index(broken, "val")
    assert f"[{name!r}] have norm(s) [{norm}" in str(e.value)


def test_pseudo_labels_are_taken_where_the_cache_has_them(av2_root: Path, tmp_path: Path) -> None:
    from queryocc_pl.data.keyframe_dataset import pseudo_maps
    from queryocc_pl.pseudolabels import PseudoLabelCache
    from queryocc_pl.supervision.frame import FrameObservation

    index = build_av2_index(av2_root, "val", keyframe_hz=10.0)
    cams = index.keyframes[0].cameras
    cache = PseudoLabelCache(tmp_path / "pseudo", dataset="av2")
    cache.write_semantics(cams[1].filename, np.full((97, 128), 3, np.uint8))  # one camera only
    cache.record("semantics", "test", {}, 1)
    sup = SupervisionConfig(source="lidar", offsets=(0,), use_semantics=True)
    frame = FrameObservation(0.0, torch.eye(4)[None], torch.eye(3)[None], [(1, 1)], torch.zeros(1))
    pseudo_maps(cache, cache.products(), sup, cams, frame)
    assert [s is not None for s in frame.semantics] == [False, True] + [False] * 5
    assert frame.semantics[1].hw == (97, 128)
    assert int(frame.semantics[1].full()[0, 0]) == 3
    assert frame.depth_m == [None] * 7
    assert frame.vfm == [None] * 7
    with pytest.raises(FileNotFoundError, match="depth"):  # the pseudo source requires depth
        pseudo_maps(
            cache, cache.products(), SupervisionConfig(source="pseudo", offsets=(0,)), cams, frame
        )
