from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from queryocc_pl.classes import TRAIN_CLASS_NAMES
from queryocc_pl.cli.prep import main
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels.images import select_images
from queryocc_pl.pseudolabels.lidar_depth import read_lidar_file, sparse_depth_map, transform_points
from queryocc_pl.pseudolabels.lidarseg import lidarseg_lookup

from .conftest import LIDAR_TOKEN, VERSION

#: nuScenes-lidarseg's category indices (its category.json), for the names the fixture uses.
LIDARSEG_INDEX = {
    "noise": 0,
    "human.pedestrian.adult": 2,
    "vehicle.car": 17,
    "flat.driveable_surface": 24,
    "flat.other": 25,
    "static.manmade": 28,
}


def _make_lidarseg_fixture(root: Path) -> np.ndarray:
    """Add lidarseg tables and labels to a copy of the sample; returns the per-point labels.

    Labels: ground (z < -1.4 m in the lidar frame) is driveable surface, the rest manmade where
    x > 0 and car where x <= 0, and every 10th point is noise (-> unknown).
    """
    tables = root / VERSION
    categories = json.loads((tables / "category.json").read_text())
    names = {c["name"] for c in categories}
    for name in LIDARSEG_INDEX:
        if name not in names:
            categories.append({"token": f"tok-{name}", "name": name, "description": ""})
    free = iter(range(40, 256))
    for c in categories:
        c["index"] = LIDARSEG_INDEX.get(c["name"], next(free))
    (tables / "category.json").write_text(json.dumps(categories))
    rel = f"lidarseg/{VERSION}/{LIDAR_TOKEN}_lidarseg.bin"
    (tables / "lidarseg.json").write_text(
        json.dumps([{"token": "seg0", "sample_data_token": LIDAR_TOKEN, "filename": rel}])
    )
    lidar_file = next((root / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))
    raw = read_lidar_file(lidar_file)
    labels = np.where(raw[:, 2] < -1.4, 24, np.where(raw[:, 0] > 0, 28, 17)).astype(np.uint8)
    labels[::10] = 0
    (root / rel).parent.mkdir(parents=True)
    labels.tofile(root / rel)
    return labels


def test_lookup_goes_through_occ3d_to_trained_ids() -> None:
    table = lidarseg_lookup(
        {0: "noise", 17: "vehicle.car", 25: "flat.other", 30: "static.vegetation", 99: "x.y"}
    )
    assert table.dtype == np.uint8
    assert table.shape == (256,)
    assert [int(table[i]) for i in (0, 17, 25, 30, 99, 200)] == [255, 3, 255, 14, 255, 255]


def test_prep_semantics_lidarseg_on_the_real_sample(sample_copy, tmp_path, capsys) -> None:
    labels = _make_lidarseg_fixture(sample_copy)
    out = tmp_path / "cache"
    argv = [
        "semantics",
        "--provider",
        "lidarseg",
        "--dataroot",
        str(sample_copy),
        "--version",
        VERSION,
    ]
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["entries"] == {"semantics": 6}
    cache = PseudoLabelCache(out)
    sel = select_images(sample_copy, VERSION)
    # Independent reference: project each class's points alone and compare where they win.
    record = sel.images[0]
    cam, key = record.camera, record.keyframe
    raw = read_lidar_file(sample_copy / key.lidar_filename)[:, :3]
    keep = np.linalg.norm(raw[:, :2], axis=1) > 1.0
    cam_SE3_lidar = (
        np.linalg.inv(cam.world_SE3_ego @ cam.ego_SE3_cam) @ key.global_SE3_ego @ key.ego_SE3_lidar
    )
    points_cam = transform_points(cam_SE3_lidar, raw[keep])
    all_depth = sparse_depth_map(points_cam, cam.intrinsics, (900, 1600))
    stored = cache.read_semantics(record.rel)
    assert stored.shape == (900, 1600)
    expected_ids = {24: TRAIN_CLASS_NAMES.index("driveable_surface"), 28: 13, 17: 3, 0: 255}
    for lidarseg_id, train_id in expected_ids.items():
        own = sparse_depth_map(points_cam[labels[keep] == lidarseg_id], cam.intrinsics, (900, 1600))
        wins = (own > 0) & (own == all_depth)
        assert wins.sum() > 50, lidarseg_id
        assert np.all(stored[wins] == train_id), lidarseg_id
    assert np.all(stored[all_depth == 0] == 255)
    counts = np.bincount(stored.ravel(), minlength=256)
    assert counts[10] > counts[3] > 0  # driveable outnumbers car in the front view


def test_prep_semantics_lidarseg_without_lidarseg_is_a_clear_error(tmp_path, capsys) -> None:
    from .conftest import SAMPLE_ROOT

    argv = [
        "semantics",
        "--provider",
        "lidarseg",
        "--dataroot",
        str(SAMPLE_ROOT),
        "--version",
        VERSION,
    ]
    assert main([*argv, "--out", str(tmp_path / "c"), "--no-progress"]) == 2
    assert "no nuScenes-lidarseg" in capsys.readouterr().err
