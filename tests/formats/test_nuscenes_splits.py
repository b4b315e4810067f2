"""``split_scenes``: the dataroot's ``splits.json`` first, the devkit's splits otherwise; a bad
file or an unknown split is an input error naming it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from queryocc_pl.errors import ConfigError, InputFileError
from queryocc_pl.formats.nuscenes_splits import split_scenes


def test_the_dataroots_splits_come_before_the_devkits(tmp_path: Path) -> None:
    (tmp_path / "splits.json").write_text(json.dumps({"val": ["scene-9"], "mine": ["a", "b"]}))
    assert split_scenes(tmp_path, "val") == ["scene-9"]
    assert split_scenes(tmp_path, "mine") == ["a", "b"]
    assert "scene-0061" in split_scenes(tmp_path, "mini_train")  # the devkit's


def test_an_unknown_split_names_the_known_ones(tmp_path: Path) -> None:
    (tmp_path / "splits.json").write_text(json.dumps({"mine": []}))
    with pytest.raises(ConfigError, match=r"unknown split 'nope' for .*known splits: \[.*'mine'"):
        split_scenes(tmp_path, "nope")


@pytest.mark.parametrize("text", ["{not json", "[1, 2]"], ids=["syntax", "not-an-object"])
def test_a_splits_file_that_is_no_table_of_scenes_is_named(tmp_path: Path, text: str) -> None:
    path = tmp_path / "splits.json"
    path.write_text(text)
    with pytest.raises(InputFileError, match=str(path)):
        split_scenes(tmp_path, "val")
