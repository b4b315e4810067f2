"""Bad input gets a clear error naming what is wrong, or (``on_bad_sample: skip``) a
deterministic substitute that is counted — for a corrupt image, an empty or truncated lidar
file, a missing, malformed (1-D, wrong size, all NaN) or out-of-range pseudo-label entry, a
missing pseudo-label manifest, missing or NaN records in the tables, and an empty point-cloud
frame. (A missing image in raise mode, a wrong version/dataroot, a config typo and a
non-finite loss are tested in tests/data, tests/cli and tests/model; evaluation leaving bad
samples out in tests/ops/test_eval_bad_samples.py.)"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.data.nuscenes_dataset import NuScenesDataset, NuScenesSampleConfig
from queryocc_pl.data.nuscenes_index import build_nuscenes_index, load_nuscenes
from queryocc_pl.formats.pixel_maps import shuffled_bytes
from queryocc_pl.pseudolabels import PseudoLabelCache, PseudoLabelMissingError
from queryocc_pl.supervision.config import SupervisionConfig

EXCERPT = Path(__file__).parents[1] / "data" / "nuscenes-mini-1sample"


def _make_simtown_copy(simtown_root: Path, tmp_path: Path) -> Path:
    root = tmp_path / "simtown"
    shutil.copytree(simtown_root, root)
    return root


def _make_datamodule(
    root: Path, source: str = "pseudo", use_semantics: bool = True, **kw: object
) -> NuScenesDataModule:
    dm = NuScenesDataModule(
        dataroot=str(root),
        version="v1.0-simtown",
        image_size=(32, 64),
        supervision=SupervisionConfig(
            source=source,  # type: ignore[arg-type]
            offsets=(0,),
            points_per_frame=500,
            n_queries=512,
            use_semantics=use_semantics,
        ),
        num_workers=0,
        pin_memory=False,
        **kw,  # type: ignore[arg-type]
    )
    dm.setup("fit")
    return dm


def _assert_skip_takes_the_next_item(
    root: Path, train: NuScenesDataset, position: int, **datamodule_args: object
) -> None:
    """With ``on_bad_sample: skip`` the unreadable item ``position`` is replaced by the next one
    and counted once."""
    skipping = _make_datamodule(root, on_bad_sample="skip", **datamodule_args).train_set
    assert skipping[position].token == train.index.keyframes[train.items[position + 1]].token
    assert skipping.bad_sample_count() == 1


def _corrupt_first_image(dm: NuScenesDataModule, root: Path) -> Path:
    train = dm.train_set
    camera = train.index.keyframes[train.items[0]].cameras[1]
    path = root / camera.filename
    path.write_bytes(b"not a jpeg")
    return path


def test_corrupt_image_raises_naming_the_file(simtown_root: Path, tmp_path: Path) -> None:
    root = _make_simtown_copy(simtown_root, tmp_path)
    dm = _make_datamodule(root)
    bad = _corrupt_first_image(dm, root)
    with pytest.raises(OSError, match=bad.name):
        dm.train_set[0]


def test_skip_substitutes_the_next_sample_deterministically_and_counts(
    simtown_root: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = _make_simtown_copy(simtown_root, tmp_path)
    dm = _make_datamodule(root, on_bad_sample="skip", max_bad_samples=2)
    _corrupt_first_image(dm, root)
    train = dm.train_set
    tokens = [train.index.keyframes[i].token for i in train.items]
    assert train[(0, 3)].token == tokens[1]  # item 0 is unreadable: item 1 of the same epoch
    assert train[(0, 3)].token == tokens[1]
    assert train[(2, 3)].token == tokens[2]  # good items are untouched
    assert train.bad_sample_count() == 2
    assert f"bad sample {tokens[0]}" in caplog.text
    with pytest.raises(RuntimeError, match="3 bad samples exceed max_bad_samples=2"):
        train[(0, 3)]


def test_missing_pseudo_label_entry_names_it_and_skip_substitutes(
    simtown_root: Path, tmp_path: Path
) -> None:
    root = _make_simtown_copy(simtown_root, tmp_path)
    dm = _make_datamodule(root)
    train = dm.train_set
    camera = train.index.keyframes[train.items[1]].cameras[0]
    entry = next((root / "pseudolabels" / "depth").rglob(Path(camera.filename).stem + "*"))
    entry.unlink()
    with pytest.raises(PseudoLabelMissingError, match=Path(camera.filename).stem):
        train[1]
    _assert_skip_takes_the_next_item(root, train, 1)


@pytest.mark.usefixtures("hand_checks")
def test_on_bad_sample_must_be_raise_or_skip(simtown_root: Path) -> None:
    with pytest.raises(ValueError, match="on_bad_sample must be 'raise' or 'skip', got 'ignore'"):
        _make_datamodule(simtown_root, on_bad_sample="ignore")


def _excerpt_copy(tmp_path: Path) -> Path:
    root = tmp_path / "nusc"
    shutil.copytree(EXCERPT, root)
    return root


def _with_first_nan(values: list) -> list:
    """``values`` (a vector or a matrix) with its first entry replaced by NaN."""
    if isinstance(values[0], list):
        return [_with_first_nan(values[0]), *values[1:]]
    return [float("nan"), *values[1:]]


@pytest.mark.parametrize(
    ("table", "field", "match"),
    [
        (
            "ego_pose.json",
            "translation",
            r"ego pose \(ego_pose \w+ in \S+ego_pose.json\): non-finite pose or calibration",
        ),
        ("calibrated_sensor.json", "rotation", "non-finite pose or calibration"),
        ("calibrated_sensor.json", "camera_intrinsic", "invalid camera_intrinsic"),
    ],
)
def test_nan_in_poses_or_calibration_is_a_clear_error(
    tmp_path: Path, table: str, field: str, match: str
) -> None:
    root = _excerpt_copy(tmp_path)
    path = root / "v1.0-mini" / table
    records = json.loads(path.read_text())
    for record in records:
        if record[field]:  # the lidar has an empty camera_intrinsic
            record[field] = _with_first_nan(record[field])
    path.write_text(json.dumps(records))
    with pytest.raises(ValueError, match=match):
        build_nuscenes_index(load_nuscenes(root, "v1.0-mini"), ["scene-0061"])


def test_empty_point_cloud_frame_names_the_sample(tmp_path: Path) -> None:
    root = _excerpt_copy(tmp_path)
    # a readable sweep whose returns all lie on the ego body (within min_lidar_range_m)
    body_points = np.zeros((10, 5), dtype=np.float32)
    body_points[:, 0] = 0.5
    for lidar in (root / "samples" / "LIDAR_TOP").glob("*.pcd.bin"):
        lidar.write_bytes(body_points.tobytes())
    index = build_nuscenes_index(load_nuscenes(root, "v1.0-mini"), ["scene-0061"])
    sup = SupervisionConfig(
        source="lidar", offsets=(0,), points_per_frame=1000, n_queries=512, use_semantics=False
    )
    dataset = NuScenesDataset(index, NuScenesSampleConfig(image_hw=(32, 96), supervision=sup))
    with pytest.raises(
        ValueError, match=f"sample {index.keyframes[0].token}: no supervision point"
    ):
        dataset[0]
    skipping = NuScenesDataset(
        index, NuScenesSampleConfig(image_hw=(32, 96), supervision=sup, on_bad_sample="skip")
    )
    with pytest.raises(RuntimeError, match=r"items 0\.\.0 \(mod 1\) are all unreadable"):
        skipping[0]
    assert skipping.bad_sample_count() == 1


# --- lidar files -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("content", "size"),
    [(b"", 0), (np.zeros(5 * 3 + 2, np.float32).tobytes(), 68)],
    ids=["zero-byte", "truncated"],
)
def test_empty_or_truncated_lidar_file_names_it_and_skip_substitutes(
    simtown_root: Path, tmp_path: Path, content: bytes, size: int
) -> None:
    root = _make_simtown_copy(simtown_root, tmp_path)
    train = _make_datamodule(root, source="lidar", use_semantics=False).train_set
    lidar = root / train.index.keyframes[train.items[0]].lidar_filename
    lidar.write_bytes(content)
    expected = f"{lidar}: lidar file is {size} bytes; expected a positive multiple of 20"
    with pytest.raises(ValueError, match=re.escape(expected)):
        train[0]
    _assert_skip_takes_the_next_item(root, train, 0, source="lidar", use_semantics=False)


# --- the pseudo-label manifest -----------------------------------------------------------------
def test_missing_manifest_with_semantic_supervision_fails_at_setup(
    simtown_root: Path, tmp_path: Path
) -> None:
    root = _make_simtown_copy(simtown_root, tmp_path)
    manifest = root / "pseudolabels" / "manifest.json"
    manifest.unlink()
    for source in ("pseudo", "lidar"):  # lidar: use_semantics labels the sweep from the cache
        with pytest.raises(FileNotFoundError) as info:
            _make_datamodule(root, source=source)
        message = str(info.value)
        assert f"pseudo-label manifest {manifest} is missing (the folder exists)" in message
        assert "supervision.use_semantics=true" in message
        assert f"pseudolabel_root={str(root / 'pseudolabels')!r}" in message
    # an explicit root that does not exist fails the same way instead of being ignored
    elsewhere = tmp_path / "no-cache"
    with pytest.raises(FileNotFoundError, match="the folder does not exist"):
        _make_datamodule(root, source="lidar", pseudolabel_root=str(elsewhere))
    # lidar without semantics reads nothing from the cache: no manifest needed
    lidar_only = _make_datamodule(root, source="lidar", use_semantics=False).train_set
    assert lidar_only[0].queries.shape == (512, 4)


def test_manifest_without_semantics_warns(
    simtown_root: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = _make_simtown_copy(simtown_root, tmp_path)
    manifest = root / "pseudolabels" / "manifest.json"
    data = json.loads(manifest.read_text())
    del data["products"]["semantics"]
    manifest.write_text(json.dumps(data))
    train = _make_datamodule(root).train_set
    assert train.cache_products == {"depth"}
    assert f"supervision.use_semantics is on but {manifest} records no 'semantics'" in caplog.text


# --- malformed pseudo-label entries ------------------------------------------------------------
def _depth_entry(train: NuScenesDataset, item: int, camera: int = 0) -> Path:
    rel = train.index.keyframes[train.items[item]].cameras[camera].filename
    return PseudoLabelCache(train.cache.root).path("depth", rel)  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("array", "match"),
    [
        (np.ones(160, np.float16), r"depth entry has shape \(160,\); expected a \(h, w\)"),
        (
            np.ones((160, 90), np.float16),
            r"depth entry is 160x90 \(h x w\) but its image is 90x160; expected the image size",
        ),
        (
            np.full((90, 160), np.nan, np.float16),
            r"depth entry \(90, 160\) holds no finite value \(all NaN/inf\)",
        ),
    ],
    ids=["1d", "transposed", "all-nan"],
)
def test_malformed_depth_entry_names_the_file_and_skip_substitutes(
    simtown_root: Path, tmp_path: Path, array: np.ndarray, match: str
) -> None:
    root = _make_simtown_copy(simtown_root, tmp_path)
    train = _make_datamodule(root).train_set
    entry = _depth_entry(train, 1)
    np.save(entry, array)
    with pytest.raises(ValueError, match=re.escape(str(entry)) + ": " + match):
        train[1]
    _assert_skip_takes_the_next_item(root, train, 1)


def test_out_of_range_semantic_id_names_the_entry_and_skip_substitutes(
    simtown_root: Path, tmp_path: Path
) -> None:
    root = _make_simtown_copy(simtown_root, tmp_path)
    train = _make_datamodule(root).train_set
    rel = train.index.keyframes[train.items[0]].cameras[2].filename
    cache = PseudoLabelCache(root / "pseudolabels")
    labels = cache.read_semantics(rel)
    # 255 (unknown) stays valid; 17 and 20 are not trained ids. Spread over the map, so any
    # window of the pixel order meets both.
    labels[0::2, 0::2] = 20
    labels[1::2, 1::2] = 17
    entry = cache.path("semantics", rel)
    entry.write_bytes(shuffled_bytes(labels))  # bypasses write_semantics' checks
    expected = f"{entry}: holds class id(s) [17, 20]; expected trained ids 0..14 or 255 (unknown)"
    with pytest.raises(ValueError, match=re.escape(expected)):
        train[0]
    _assert_skip_takes_the_next_item(root, train, 0)


# --- missing table records ---------------------------------------------------------------------
def _drop_lidar_sample_data(root: Path) -> str:
    path = root / "v1.0-mini" / "sample_data.json"
    records = json.loads(path.read_text())
    path.write_text(json.dumps([r for r in records if "LIDAR_TOP" not in r["filename"]]))
    return "no LIDAR_TOP key-frame sample_data record"


def _drop_lidar_ego_pose(root: Path) -> str:
    records = json.loads((root / "v1.0-mini" / "sample_data.json").read_text())
    lidar = next(r for r in records if "LIDAR_TOP" in r["filename"])
    path = root / "v1.0-mini" / "ego_pose.json"
    poses = json.loads(path.read_text())
    path.write_text(json.dumps([p for p in poses if p["token"] != lidar["ego_pose_token"]]))
    return f"LIDAR_TOP: ego_pose record '{lidar['ego_pose_token']}' is missing (expected in"


def _drop_camera_ego_pose(root: Path) -> str:
    records = json.loads((root / "v1.0-mini" / "sample_data.json").read_text())
    camera = next(r for r in records if "CAM_BACK/" in r["filename"])
    path = root / "v1.0-mini" / "ego_pose.json"
    poses = json.loads(path.read_text())
    path.write_text(json.dumps([p for p in poses if p["token"] != camera["ego_pose_token"]]))
    return f"(CAM_BACK): ego_pose record '{camera['ego_pose_token']}' is missing"


@pytest.mark.parametrize(
    "drop", [_drop_lidar_sample_data, _drop_lidar_ego_pose, _drop_camera_ego_pose]
)
def test_missing_table_record_names_the_sample_and_the_record(tmp_path: Path, drop) -> None:
    root = _excerpt_copy(tmp_path)
    token = json.loads((root / "v1.0-mini" / "sample.json").read_text())[0]["token"]
    expected = drop(root)
    with pytest.raises(ValueError, match=f"sample {token}") as info:
        build_nuscenes_index(load_nuscenes(root, "v1.0-mini"), ["scene-0061"])
    assert expected in str(info.value)
