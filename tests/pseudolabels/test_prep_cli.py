from __future__ import annotations

import pytest

from queryocc_pl.cli.prep import main

from .conftest import SAMPLE_ROOT, VERSION


def test_help_lists_every_subcommand(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for command in ("depth", "semantics", "vfm", "import", "frequencies"):
        assert command in text
    with pytest.raises(SystemExit):
        main(["import", "--help"])
    assert "gaussianflowocc" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["depth", "--help"])
    text = capsys.readouterr().out
    for flag in (
        "--dataroot",
        "--version",
        "--split",
        "--scenes",
        "--out",
        "--limit",
        "--sweeps",
        "--repo",
    ):
        assert flag in text


def test_dataset_selection_errors(tmp_path, capsys) -> None:
    base = ["depth", "--provider", "lidar", "--out", str(tmp_path / "c"), "--no-progress"]
    with pytest.raises(SystemExit) as exit_info:
        main([*base, "--dataroot", str(SAMPLE_ROOT), "--split", "val", "--scenes", "scene-0061"])
    assert exit_info.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
    assert main([*base, "--dataroot", str(tmp_path), "--version", VERSION]) == 2
    assert "nuScenes tables not found" in capsys.readouterr().err
    assert (
        main([*base, "--dataroot", str(SAMPLE_ROOT), "--version", VERSION, "--split", "nope"]) == 2
    )
    assert "unknown nuScenes split 'nope'" in capsys.readouterr().err
    assert (
        main([*base, "--dataroot", str(SAMPLE_ROOT), "--version", VERSION, "--split", "mini_val"])
        == 2
    )
    assert "has no scene" in capsys.readouterr().err
    assert (
        main([*base, "--dataroot", str(SAMPLE_ROOT), "--version", VERSION, "--scenes", "scene-9"])
        == 2
    )
    assert "scene-9" in capsys.readouterr().err
    assert main([*base, "--dataroot", str(SAMPLE_ROOT), "--version", VERSION, "--limit", "0"]) == 2
    assert "--limit must be >= 1" in capsys.readouterr().err
    assert main([*base, "--dataroot", str(SAMPLE_ROOT), "--version", VERSION, "--scale", "2"]) == 2
    assert "--scale must be in (0, 1]" in capsys.readouterr().err
