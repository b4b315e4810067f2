"""End to end: queryocc-sim output loads in nuscenes-devkit, is consistent, deterministic, resumable."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes

from queryocc_pl.classes import OCC3D_FREE_ID, TRAIN_TO_OCC3D
from queryocc_pl.pseudolabels import PseudoLabelCache
from simtown import nuscenes_writer as nw
from simtown.cli import main
from simtown.config import SimConfig
from simtown.generate import write_world
from simtown.layout import generate_world
from simtown.occupancy import occupancy_semantics
from simtown.pseudo_noise import flip_labels, noisy_depth
from simtown.rig import quaternion_wxyz_to_matrix, se3_matrix
from simtown.world import KEYFRAME_PERIOD_S

ARGS = [
    "--scenes",
    "2",
    "--frames",
    "3",
    "--image-size",
    "160",
    "90",
    "--val-scenes",
    "1",
    "--lidar-azimuth-steps",
    "512",
]


def _run(out: Path, seed: int = 0, extra: tuple[str, ...] = ()) -> Path:
    assert main(["--out", str(out), "--seed", str(seed), *ARGS, *extra]) == 0
    return out


def _tree_bytes(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _run(tmp_path_factory.mktemp("simtown") / "a")


@pytest.fixture(scope="module")
def nusc(dataset: Path) -> NuScenes:
    return NuScenes(version="v1.0-simtown", dataroot=str(dataset), verbose=False)


def _pose(record: dict) -> np.ndarray:
    return se3_matrix(quaternion_wxyz_to_matrix(record["rotation"]), record["translation"])


def test_devkit_loads_and_references_resolve(dataset: Path, nusc: NuScenes) -> None:
    assert sorted(p.stem for p in (dataset / "v1.0-simtown").glob("*.json")) == sorted(
        nw.TABLE_NAMES
    )
    assert len(nusc.scene) == 2
    assert len(nusc.sample) == 6
    for sample in nusc.sample:
        assert len(sample["data"]) == 7  # six cameras + LIDAR_TOP
        for sd_token in sample["data"].values():
            assert Path(nusc.get_sample_data_path(sd_token)).is_file()
    for sd in nusc.sample_data:
        assert nusc.get("ego_pose", sd["ego_pose_token"])["token"] == sd["token"]
        nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        nusc.get("sample", sd["sample_token"])
        for link in ("prev", "next"):
            if sd[link]:
                other = nusc.get("sample_data", sd[link])
                assert other["channel"] == sd["channel"]
        assert Path(dataset, sd["filename"]).is_file()
        assert len(sd["token"]) == 32
        assert int(sd["token"], 16) >= 0
    for scene in nusc.scene:
        tokens = [scene["first_sample_token"]]
        while nusc.get("sample", tokens[-1])["next"]:
            tokens.append(nusc.get("sample", tokens[-1])["next"])
        assert len(tokens) == scene["nbr_samples"] == 3
        assert tokens[-1] == scene["last_sample_token"]
        ts = [nusc.get("sample", t)["timestamp"] for t in tokens]
        assert np.diff(ts).tolist() == [500000, 500000]
    # One sweep between keyframes: a lidar chain of 5 per scene, keyframes at positions 0, 2, 4.
    lidar = [sd for sd in nusc.sample_data if sd["channel"] == "LIDAR_TOP"]
    assert len(lidar) == 2 * 5
    assert sum(not sd["is_key_frame"] for sd in lidar) == 4
    assert all(sd["filename"].startswith("sweeps/") for sd in lidar if not sd["is_key_frame"])
    for ann in nusc.sample_annotation:
        inst = nusc.get("instance", ann["instance_token"])
        nusc.get("visibility", ann["visibility_token"])
        assert ann["category_name"] == nusc.get("category", inst["category_token"])["name"]
    for inst in nusc.instance:
        assert (
            nusc.get("sample_annotation", inst["first_annotation_token"])["instance_token"]
            == inst["token"]
        )
    assert len(nusc.sample_annotation) > 20
    assert nusc.get("map", nusc.log[0]["map_token"])["mask"].mask().max() == 255
    _, _boxes, intrinsics = nusc.get_sample_data(nusc.sample[0]["data"]["CAM_FRONT"])
    assert intrinsics.shape == (3, 3)
    assert intrinsics[0, 0] == pytest.approx(1266.417203046554 * 0.1)
    splits = json.loads((dataset / "splits.json").read_text())
    assert splits == {"train": ["scene-0000"], "val": ["scene-0001"]}
    meta = json.loads((dataset / "SIMTOWN.json").read_text())
    assert meta["seed"] == 0
    assert meta["generator_version"] == "simtown-3"


def test_occ3d_labels_match_the_real_format(dataset: Path, nusc: NuScenes) -> None:
    sample = nusc.sample[1]
    scene = nusc.get("scene", sample["scene_token"])
    labels = np.load(dataset / "gts" / scene["name"] / sample["token"] / "labels.npz")
    assert sorted(labels.files) == ["mask_camera", "mask_lidar", "semantics"]
    for key in labels.files:
        assert labels[key].dtype == np.uint8
        assert labels[key].shape == (200, 200, 16)
    sem = labels["semantics"]
    assert set(np.unique(labels["mask_camera"])) == {0, 1}
    assert sem.max() == OCC3D_FREE_ID
    assert 0.02 < (sem != OCC3D_FREE_ID).mean() < 0.6
    assert not np.isin(sem, [0, 12]).any()  # simtown has no "others" / "other_flat"
    cam = labels["mask_camera"].astype(bool)
    assert 0.05 < cam.mean() < 0.6
    assert (sem[cam] != OCC3D_FREE_ID).any()


def test_lidar_projects_onto_matching_rendered_depth(dataset: Path, nusc: NuScenes) -> None:
    cache = PseudoLabelCache(dataset / "pseudolabels", "simtown")
    sample = nusc.sample[1]
    lidar_sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    points = np.fromfile(nusc.get_sample_data_path(lidar_sd["token"]), np.float32).reshape(-1, 5)
    global_T_lidar = _pose(nusc.get("ego_pose", lidar_sd["ego_pose_token"])) @ _pose(
        nusc.get("calibrated_sensor", lidar_sd["calibrated_sensor_token"])
    )
    checked = 0
    for channel in ("CAM_FRONT", "CAM_BACK_LEFT"):
        sd = nusc.get("sample_data", sample["data"][channel])
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        global_T_cam = _pose(nusc.get("ego_pose", sd["ego_pose_token"])) @ _pose(cs)
        cam_T_lidar = np.linalg.inv(global_T_cam) @ global_T_lidar
        pts = points[:, :3] @ cam_T_lidar[:3, :3].T + cam_T_lidar[:3, 3]
        k = np.array(cs["camera_intrinsic"])
        z = pts[:, 2]
        front = z > 1.0
        u = (k[0, 0] * pts[front, 0] / z[front] + k[0, 2]).astype(int)
        v = (k[1, 1] * pts[front, 1] / z[front] + k[1, 2]).astype(int)
        inside = (u >= 0) & (u < sd["width"]) & (v >= 0) & (v < sd["height"])
        depth = cache.read_depth(sd["filename"])
        assert depth.shape == (sd["height"], sd["width"])
        rendered = depth[v[inside], u[inside]]
        lidar_z = z[front][inside]
        close = np.abs(rendered - lidar_z) < 0.03 * lidar_z + 0.05
        assert inside.sum() > 300
        assert close.mean() > 0.9  # the rest: silhouette edges and objects moved between captures
        checked += 1
    assert checked == 2


def test_pseudolabels_cache(dataset: Path, nusc: NuScenes) -> None:
    cache = PseudoLabelCache(dataset / "pseudolabels", "simtown")
    assert cache.products() == {"depth", "semantics"}
    assert cache.manifest()["products"]["depth"]["count"] == 2 * 3 * 6
    sd = nusc.get("sample_data", nusc.sample[0]["data"]["CAM_FRONT"])
    labels = cache.read_semantics(sd["filename"])
    depth = cache.read_depth(sd["filename"])
    assert labels.dtype == np.uint8
    assert labels.shape == (90, 160)
    assert set(np.unique(labels)) <= set(range(15)) | {255}
    # sky: no class, and the far depth a metric-depth model would give (free-space rays)
    sky = labels == 255
    assert sky.any()
    np.testing.assert_array_equal(depth[sky], np.full(int(sky.sum()), 300.0, np.float32))
    assert (depth[~sky] > 0).all()
    assert depth[~sky].max() < 300.0


def test_determinism_and_resume(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Same seed, fresh folder, resumed after a partial run: byte-identical to the fixture.
    reference = _tree_bytes(dataset)
    partial = tmp_path / "b"
    assert main(["--out", str(partial), "--seed", "0", *ARGS[:1], "1", *ARGS[2:]]) == 0
    # That was a 1-scene dataset: its scene-0000 is reusable only with the same parameters,
    # so rerunning with 2 scenes is refused; reuse its scene files for a 2-scene resume instead.
    assert main(["--out", str(partial), "--seed", "0", *ARGS]) == 2
    assert "made with parameters" in capsys.readouterr().err
    for p in (partial / ".simtown" / "scenes").glob("*.json"):
        p.unlink()
    resumed = tmp_path / "c"
    (resumed / ".simtown" / "scenes").mkdir(parents=True)
    frag = dataset / ".simtown" / "scenes" / "scene-0000.json"
    (resumed / ".simtown" / "scenes" / "scene-0000.json").write_bytes(frag.read_bytes())
    map_0 = nw.make_token(0, "scene-0000", "map")
    lidarseg_0 = {r["filename"] for r in json.loads(frag.read_text())["tables"]["lidarseg"]}
    for rel, data in reference.items():
        if "scene-0000" in rel or "-0000__" in rel or map_0 in rel or rel in lidarseg_0:
            (resumed / rel).parent.mkdir(parents=True, exist_ok=True)
            (resumed / rel).write_bytes(data)
    _run(resumed)  # renders only scene-0001, then writes the tables
    after = _tree_bytes(resumed)
    assert after.keys() == reference.keys()
    assert [k for k in reference if after[k] != reference[k]] == []
    # The scene-0000 files of the 1-scene run are identical too (a scene depends only on the
    # seed, its index and the rendering parameters).
    single = _tree_bytes(partial)
    shared = [
        k for k in single if k.startswith(("gts/", "samples/", "sweeps/", "pseudolabels/depth"))
    ]
    assert len(shared) > 40
    assert all(single[k] == reference[k] for k in shared)


def test_different_seed_gives_different_data(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "d"
    assert (
        main(
            [
                "--out",
                str(out),
                "--seed",
                "1",
                "--scenes",
                "1",
                "--frames",
                "1",
                "--image-size",
                "160",
                "90",
                "--val-scenes",
                "0",
                "--lidar-azimuth-steps",
                "512",
                "--sweeps",
                "0",
            ]
        )
        == 0
    )
    other_labels = sorted((out / "gts").rglob("labels.npz"))[0].read_bytes()
    ref_labels = {p.read_bytes() for p in (dataset / "gts").rglob("labels.npz")}
    assert other_labels not in ref_labels
    assert json.loads((out / "v1.0-simtown" / "sample.json").read_text())[0]["token"] not in {
        s["token"] for s in json.loads((dataset / "v1.0-simtown" / "sample.json").read_text())
    }


def test_rerun_with_other_parameters_is_refused(
    dataset: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = _tree_bytes(dataset)
    argv = ["--out", str(dataset), "--seed", "0", *ARGS, "--depth-noise", "0.01"]
    assert main(argv) == 2
    assert "made with parameters" in capsys.readouterr().err
    config = SimConfig(
        scenes=2,
        frames=3,
        image_width=160,
        image_height=90,
        val_scenes=1,
        lidar_azimuth_steps=512,
        depth_noise=0.01,
    )
    with pytest.raises(ValueError, match="made with parameters"):
        write_world(config, dataset, progress=False)
    assert _tree_bytes(dataset) == before  # nothing overwritten


def test_noise_models() -> None:
    rng = np.random.default_rng(0)
    depth = np.full((50, 40), 20.0, np.float32)
    depth[0] = 0.0
    noisy = noisy_depth(depth, 0.005, rng)
    assert (noisy[0] == 0).all()
    inverse_error = 1.0 / noisy[1:] - 1.0 / 20.0
    assert abs(inverse_error.std() - 0.005) < 0.0005
    assert abs(inverse_error.mean()) < 0.0005
    labels = np.full((50, 40), 3, np.uint8)
    labels[0] = 255
    flipped = flip_labels(labels, 0.2, rng)
    changed = flipped != labels
    assert changed.sum() == round(0.2 * 49 * 40)
    assert not changed[0].any()
    assert flipped[1:].max() < 15
    with pytest.raises(ValueError, match="label-flip"):
        SimConfig(label_flip=1.5)


def test_every_trained_class_appears_in_a_default_scene() -> None:
    """All 15 classes in the Occ3D GT of one default-length scene (4 of its 10 keyframes)."""
    frames = SimConfig().frames
    assert frames == 10
    world = generate_world(np.random.default_rng(np.random.SeedSequence([0, 0, 0])), frames)
    seen: set[int] = set()
    for k in (0, 3, 6, 9):
        t = k * KEYFRAME_PERIOD_S
        sem = occupancy_semantics(world.primitives_at(t), world.ground, world.town_SE3_ego(t))
        seen |= set(np.unique(sem).tolist())
    assert set(TRAIN_TO_OCC3D) <= seen
