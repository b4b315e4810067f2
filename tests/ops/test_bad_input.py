"""Bad input gets a clear error naming what is wrong, or (``on_bad_sample: skip``) a
deterministic substitute that is counted — for a corrupt image, a missing pseudo-label entry,
NaN in calibration or poses, and an empty point-cloud frame. (A missing image in raise mode, a
wrong version/dataroot, a config typo and a non-finite loss are tested in tests/data,
tests/cli and tests/model.)"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.data.nuscenes_dataset import NuScenesDataset, NuScenesSampleConfig
from queryocc_pl.data.nuscenes_index import build_nuscenes_index, load_nuscenes
from queryocc_pl.data.supervision_builder import SupervisionConfig
from queryocc_pl.pseudolabels import PseudoLabelMissingError

EXCERPT = Path(__file__).parents[1] / "data" / "nuscenes-mini-1sample"


def _make_simtown_copy(simtown_root: Path, tmp_path: Path) -> Path:
    root = tmp_path / "simtown"
    shutil.copytree(simtown_root, root)
    return root


def _make_datamodule(root: Path, **kw: object) -> NuScenesDataModule:
    dm = NuScenesDataModule(
        dataroot=str(root),
        version="v1.0-simtown",
        image_size=(32, 64),
        supervision=SupervisionConfig(
            source="pseudo", offsets=(0,), points_per_frame=500, n_queries=512
        ),
        num_workers=0,
        pin_memory=False,
        **kw,  # type: ignore[arg-type]
    )
    dm.setup("fit")
    return dm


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
    skipping = _make_datamodule(root, on_bad_sample="skip").train_set
    assert skipping[1].token == train.index.keyframes[train.items[2]].token
    assert skipping.bad_sample_count() == 1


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
        ("ego_pose.json", "translation", "ego pose: non-finite pose or calibration"),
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
    for lidar in (root / "samples" / "LIDAR_TOP").glob("*.pcd.bin"):
        lidar.write_bytes(b"")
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
