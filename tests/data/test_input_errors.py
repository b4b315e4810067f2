"""The data readers' input errors are :class:`~queryocc_pl.errors.QueryOccInputError`s (exit 2
through ``queryocc-cli``, tests/cli/test_user_errors.py) that keep the builtin type their callers
catch, and name the file and record: a sample token that a table refers to but no table holds,
a labels.npz without ``semantics``, NaN in an ego pose, a corrupt image."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from queryocc_pl.data.image_transform import read_rgb
from queryocc_pl.data.nuscenes_index import build_nuscenes_index, load_nuscenes
from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.formats.occ3d import load_occ3d_labels

EXCERPT = Path(__file__).parent / "nuscenes-mini-1sample"
VERSION = "v1.0-mini"


def _make_excerpt_copy(tmp_path: Path) -> Path:
    root = tmp_path / "nusc"
    shutil.copytree(EXCERPT, root)
    return root


def test_missing_sample_token_names_the_token_and_both_tables(tmp_path: Path) -> None:
    root = _make_excerpt_copy(tmp_path)
    samples = root / VERSION / "sample.json"
    (token,) = [record["token"] for record in json.loads(samples.read_text())]
    samples.write_text("[]")
    with pytest.raises(KeyError) as info:
        load_nuscenes(root, VERSION)
    assert isinstance(info.value, QueryOccInputError)
    message = str(info.value)
    assert f"{root / VERSION / 'sample_data.json'}: record " in message
    assert f"refers to sample_token {token!r}, which is not in {samples}" in message


def test_a_table_that_is_not_json_is_named(tmp_path: Path) -> None:
    root = _make_excerpt_copy(tmp_path)
    table = root / VERSION / "calibrated_sensor.json"
    table.write_text(table.read_text()[:-40])  # cut short, as by a failed copy
    with pytest.raises(QueryOccInputError) as info:
        load_nuscenes(root, VERSION)
    assert str(info.value).startswith(f"{table}: not valid JSON (")


def test_nan_ego_pose_is_an_input_error(tmp_path: Path) -> None:
    root = _make_excerpt_copy(tmp_path)
    path = root / VERSION / "ego_pose.json"
    poses = json.loads(path.read_text())
    for pose in poses:
        pose["translation"][0] = float("nan")
    path.write_text(json.dumps(poses))
    with pytest.raises(QueryOccInputError, match="non-finite pose or calibration"):
        build_nuscenes_index(load_nuscenes(root, VERSION), ["scene-0061"])


def test_labels_npz_without_semantics_is_an_input_error(tmp_path: Path) -> None:
    path = tmp_path / "labels.npz"
    np.savez(path, mask_camera=np.ones((200, 200, 16), np.uint8))
    with pytest.raises(QueryOccInputError, match=f"{path}: missing key 'semantics'"):
        load_occ3d_labels(path)


def test_corrupt_or_missing_image_is_an_input_error_and_an_oserror(tmp_path: Path) -> None:
    image = tmp_path / "a.jpg"
    image.write_bytes(b"not a jpeg")
    for path, what in ((image, "cannot be decoded"), (tmp_path / "b.jpg", "is missing")):
        with pytest.raises(OSError, match=what) as info:
            read_rgb(path)
        assert isinstance(info.value, QueryOccInputError)
        assert str(path) in str(info.value)
