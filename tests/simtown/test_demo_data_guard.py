"""``make demo`` refuses a cached simtown of other parameters instead of training on it."""

from __future__ import annotations

import json
from pathlib import Path

from simtown.demo import DEMO_SIM, DEMO_WORLD, _other_simtown, main


def test_absent_or_matching_simtown_is_accepted(tmp_path: Path) -> None:
    assert _other_simtown(tmp_path / "missing") is None
    (tmp_path / "SIMTOWN.json").write_text(json.dumps({**DEMO_SIM, "image_width": 400}))
    assert _other_simtown(tmp_path) is None
    assert DEMO_SIM == {"scenes": 16, "frames": 10, "seed": 0, "val_scenes": 4}
    assert DEMO_WORLD.config().as_dict()["scenes"] == 16


def test_other_parameters_are_refused_with_the_folder_named(tmp_path: Path, capsys) -> None:
    (tmp_path / "SIMTOWN.json").write_text(json.dumps({**DEMO_SIM, "scenes": 8, "frames": 20}))
    why = _other_simtown(tmp_path)
    assert why is not None
    assert str(tmp_path) in why
    assert "'scenes': 8" in why
    assert main(["--data", str(tmp_path)]) == 2  # refused before any generation or training
    assert "move or delete" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["SIMTOWN.json"]  # nothing touched


def test_unreadable_record_is_reported(tmp_path: Path) -> None:
    (tmp_path / "SIMTOWN.json").write_text("{not json")
    why = _other_simtown(tmp_path)
    assert why is not None
    assert "unreadable" in why
