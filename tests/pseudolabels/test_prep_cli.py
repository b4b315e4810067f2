from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from queryocc_pl.cli import prep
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


def _run_prep_out(out: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """``queryocc-prep depth ... --out OUT`` in-process (its ``main``; the console script's own
    process and exit status: tests/cli/test_exit_status.py): the exit status and stderr."""
    argv = ["depth", "--provider", "lidar", "--dataroot", str(SAMPLE_ROOT), "--version", VERSION]
    code = main([*argv, "--out", str(out), "--no-progress"])
    return code, capsys.readouterr().err


def _assert_one_line_error(result: tuple[int, str], *parts: str) -> None:
    code, err = result
    assert code == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("queryocc-prep: error: --out ")
    for part in parts:
        assert part in lines[0]


def test_out_below_a_file_is_a_one_line_error(tmp_path, capsys) -> None:
    # Fails for root too (NotADirectoryError), unlike a read-only folder.
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    proc = _run_prep_out(blocker / "sub", capsys)
    _assert_one_line_error(
        proc, str(blocker / "sub"), f"lies below the file {blocker}, cannot create a folder there"
    )
    proc = _run_prep_out(blocker, capsys)
    _assert_one_line_error(proc, str(blocker), "is not a folder")


def _read_only_folder(path: Path) -> Path:
    """A chmod 0555 folder; skips the test where writes into it succeed (root, CAP_DAC_OVERRIDE)."""
    path.mkdir()
    path.chmod(0o555)
    try:
        (path / "probe").touch()
    except PermissionError:
        return path
    (path / "probe").unlink()
    path.chmod(0o755)
    pytest.skip("this user writes into chmod 0555 folders (root): see the tests beside")


def test_read_only_out_folder_is_a_one_line_error(tmp_path, capsys) -> None:
    read_only = _read_only_folder(tmp_path / "ro")
    try:
        proc = _run_prep_out(read_only, capsys)
        _assert_one_line_error(proc, str(read_only), "cannot write into this folder")
        proc = _run_prep_out(
            read_only / "cache", capsys
        )  # the folder to create: its parent decides
        _assert_one_line_error(proc, str(read_only / "cache"), f"its parent {read_only}")
    finally:
        read_only.chmod(0o755)
    assert list(read_only.iterdir()) == []


def test_unwritable_out_folder_fails_before_any_work(tmp_path, monkeypatch, capsys) -> None:
    # What a read-only folder does to a non-root user, simulated so that it runs as root too.
    def refuse(*args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    monkeypatch.setattr(prep, "select_images", lambda *a, **k: pytest.fail("work started"))
    argv = ["depth", "--provider", "lidar", "--dataroot", str(SAMPLE_ROOT), "--version", VERSION]
    assert main([*argv, "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"queryocc-prep: error: --out {tmp_path}: cannot write into this folder "
        "(Permission denied)\n"
    )
