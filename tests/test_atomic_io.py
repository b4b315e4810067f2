"""Atomic writes honour the umask (cache, simtown, prep) and leave nothing behind on failure."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from queryocc_pl.atomic_io import (
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    folder_write_problem,
    remove_stale_temps,
)

SAMPLE_ROOT = Path(__file__).resolve().parent / "data" / "nuscenes-mini-1sample"


def _tiny_sim_config():
    from simtown.config import SimConfig

    return SimConfig(
        scenes=1,
        frames=1,
        val_scenes=0,
        seed=2,
        image_width=64,
        image_height=36,
        lidar_azimuth_steps=64,
    )


@pytest.fixture
def umask() -> Iterator[None]:
    """Restore the process umask after a test that sets it (tests run one at a time)."""
    old = os.umask(0o022)
    os.umask(old)
    yield
    os.umask(old)


def _modes(root: Path) -> dict[str, int]:
    """Permission bits of every file under ``root``, by relative path."""
    return {
        str(p.relative_to(root)): stat.S_IMODE(p.stat().st_mode)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _assert_all_modes(root: Path, expected: int, at_least: int) -> None:
    modes = _modes(root)
    assert len(modes) >= at_least, sorted(modes)
    wrong = {name: oct(mode) for name, mode in modes.items() if mode != expected}
    assert not wrong, f"expected {oct(expected)} everywhere, got {wrong}"


@pytest.mark.parametrize(
    ("mask", "expected"),
    [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)],
    ids=["022", "077", "002"],
)
@pytest.mark.usefixtures("umask")
def test_every_writer_gives_the_mode_of_the_umask(tmp_path, mask, expected):
    os.umask(mask)
    atomic_write_bytes(tmp_path / "a" / "bytes.bin", b"\x00\x01")
    atomic_write_text(tmp_path / "text.json", "{}")
    with atomic_path(tmp_path / "lib.npz", suffix=".tmp.npz") as tmp:
        np.savez(tmp, x=np.arange(3))
    assert _modes(tmp_path) == {"a/bytes.bin": expected, "text.json": expected, "lib.npz": expected}
    assert (tmp_path / "a" / "bytes.bin").read_bytes() == b"\x00\x01"
    with np.load(tmp_path / "lib.npz") as data:
        assert data["x"].tolist() == [0, 1, 2]


@pytest.mark.usefixtures("umask")
def test_replacing_a_file_takes_the_mode_of_the_umask(tmp_path):
    path = tmp_path / "entry.npy"
    path.write_bytes(b"old")
    path.chmod(0o600)  # as the mkstemp writer used to leave it
    os.umask(0o022)
    atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"new"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def _crash_mid_write(path: Path) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("half a fi")
        raise RuntimeError("writer crashed")


def test_failed_write_leaves_the_old_file_and_no_temp_file(tmp_path, monkeypatch):
    path = tmp_path / "manifest.json"
    path.write_text("old")

    def broken_fsync(fd: int) -> None:
        raise OSError(5, "Input/output error")

    with monkeypatch.context() as patched:
        patched.setattr(os, "fsync", broken_fsync)
        with pytest.raises(OSError, match="Input/output error"):
            atomic_write_bytes(path, b"new content")
    with pytest.raises(TypeError):
        atomic_write_bytes(path, "text is not bytes")  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="writer crashed"):
        _crash_mid_write(path)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]


def test_temp_files_are_hidden_beside_the_target_and_unique(tmp_path):
    seen = []
    for _ in range(3):
        with atomic_path(tmp_path / "log.db", suffix=".partial") as tmp:
            assert tmp.parent == tmp_path
            assert tmp.name.startswith(".log.db.")
            assert tmp.name.endswith(".partial")
            assert tmp.stat().st_size == 0  # created before the block, with the umask's mode
            seen.append(tmp.name)
    assert len(set(seen)) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.db"]


def test_a_killed_manifest_write_leaves_a_temp_that_the_next_write_removes(tmp_path):
    """SIGKILL-like death inside an atomic write of the cache manifest (a prep shard killed while
    recording) leaves its temp file; the manifest's next writer removes it, not other temps."""
    from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache

    cache = PseudoLabelCache(tmp_path)
    cache.record("depth", "test", {"seed": 1}, 0)
    killed = subprocess.run(
        [
            sys.executable,
            "-c",
            "import os, sys\n"
            "from queryocc_pl.atomic_io import atomic_path\n"
            "with atomic_path(sys.argv[1]) as tmp:\n"
            "    tmp.write_bytes(b'{')\n"
            "    os._exit(9)\n",
            str(cache.manifest_path),
        ],
        timeout=60,
    )
    assert killed.returncode == 9
    assert len(list(tmp_path.glob(".manifest.json.*.tmp"))) == 1  # the killed write's temp
    other = tmp_path / ".depth.npy.0123abcd.tmp"  # another file's write: not the manifest's
    other.write_bytes(b"")
    cache.record("depth", "test", {"seed": 1}, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == [other.name, "manifest.json"]
    assert cache.manifest()["products"]["depth"]["count"] == 1
    assert remove_stale_temps(cache.manifest_path) == []


def test_errors_name_the_target_not_the_temp_file(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(NotADirectoryError) as below_a_file:
        atomic_write_bytes(blocker / "sub" / "x.bin", b"")
    assert below_a_file.value.filename == str(blocker / "sub")
    with pytest.raises(NotADirectoryError) as file_as_folder:
        atomic_write_bytes(blocker / "x.bin", b"")
    assert file_as_folder.value.filename == str(blocker)
    read_only = tmp_path / "ro"
    read_only.mkdir()
    read_only.chmod(0o555)
    if os.access(read_only, os.W_OK):  # root (CAP_DAC_OVERRIDE) writes into it anyway
        return
    with pytest.raises(PermissionError) as denied:
        atomic_write_bytes(read_only / "x.bin", b"")
    assert denied.value.filename == str(read_only / "x.bin")
    assert list(read_only.iterdir()) == []


@pytest.mark.parametrize(("mask", "expected"), [(0o022, 0o644), (0o077, 0o600)], ids=["022", "077"])
@pytest.mark.usefixtures("umask")
def test_pseudolabel_cache_files_follow_the_umask(tmp_path, mask, expected):
    from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache

    os.umask(mask)
    cache = PseudoLabelCache(tmp_path, dataset="nuscenes")
    cache.write_depth("samples/CAM_FRONT/a.jpg", np.ones((4, 6), np.float32))
    cache.write_semantics("samples/CAM_FRONT/a.jpg", np.zeros((4, 6), np.uint8))
    cache.write_vfm("samples/CAM_FRONT/a.jpg", np.zeros((2, 3, 4), np.float32))
    cache.record("depth", "test", {}, 1)
    _assert_all_modes(tmp_path, expected, at_least=4)


@pytest.mark.usefixtures("umask")
def test_simtown_nuscenes_files_are_readable_by_others_under_umask_022(tmp_path):
    from simtown.generate import write_world

    os.umask(0o022)
    write_world(_tiny_sim_config(), tmp_path, progress=False)
    # images, sweeps, Occ3D labels, pseudo-labels, map, tables, splits, manifest
    _assert_all_modes(tmp_path, 0o644, at_least=20)


@pytest.mark.usefixtures("umask")
def test_simtown_nuplan_export_follows_umask_077(tmp_path):
    from simtown.generate import write_world

    os.umask(0o077)
    write_world(
        _tiny_sim_config(),
        tmp_path,
        "nuplan",
        sweeps_per_keyframe=1,
        pseudolabels=True,
        progress=False,
    )
    assert any(name.endswith(".db") for name in _modes(tmp_path))
    _assert_all_modes(tmp_path, 0o600, at_least=10)


@pytest.mark.skipif(not SAMPLE_ROOT.is_dir(), reason="needs tests/data/nuscenes-mini-1sample")
@pytest.mark.parametrize(("mask", "expected"), [(0o022, 0o644), (0o077, 0o600)], ids=["022", "077"])
@pytest.mark.usefixtures("umask")
def test_prep_cache_follows_the_umask(tmp_path, mask, expected, capsys):
    from queryocc_pl.cli.prep import main as prep_main

    os.umask(mask)
    out = tmp_path / "cache"
    argv = ["depth", "--provider", "lidar", "--dataroot", str(SAMPLE_ROOT), "--version"]
    argv += ["v1.0-mini", "--limit", "1", "--out", str(out), "--no-progress"]
    assert prep_main(argv) == 0
    assert '"processed": 1' in capsys.readouterr().out
    _assert_all_modes(out, expected, at_least=2)  # the depth map and the manifest


def test_folder_write_problem_names_the_reason_and_creates_nothing(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert folder_write_problem(tmp_path) is None
    assert folder_write_problem(tmp_path / "new" / "deeper") is None  # tmp_path decides
    assert folder_write_problem(blocker) == "is not a folder"
    assert folder_write_problem(blocker / "sub") == (
        f"lies below the file {blocker}, cannot create a folder there"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]
