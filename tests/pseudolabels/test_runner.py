from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from queryocc_pl.cli.prep import main
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels.images import PrepError
from queryocc_pl.pseudolabels.lidar_depth import LidarDepthProvider
from queryocc_pl.pseudolabels.runner import ProductSpec, run_resumable

from .conftest import SAMPLE_ROOT, VERSION

ARGV = ["depth", "--provider", "lidar", "--dataroot", str(SAMPLE_ROOT), "--version", VERSION]
ARGV += ["--scale", "0.25", "--no-progress"]


def _tree_bytes(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_killed_run_resumes_to_byte_identical_cache(tmp_path, monkeypatch, capsys) -> None:
    full, resumed = tmp_path / "full", tmp_path / "resumed"
    assert main([*ARGV, "--out", str(full)]) == 0
    capsys.readouterr()

    original = LidarDepthProvider.__call__
    calls = {"n": 0}

    def dies_after_three(self, record):
        if calls["n"] == 3:
            raise KeyboardInterrupt  # what a kill looks like to the loop: nothing after it runs
        calls["n"] += 1
        return original(self, record)

    monkeypatch.setattr(LidarDepthProvider, "__call__", dies_after_three)
    with pytest.raises(KeyboardInterrupt):
        main([*ARGV, "--out", str(resumed)])
    assert len(list((resumed / "depth").rglob("*.npy"))) == 3
    assert not list(resumed.rglob("*.tmp"))
    entry = json.loads((resumed / "manifest.json").read_text())["products"]["depth"]
    assert entry["complete"] is False

    monkeypatch.setattr(LidarDepthProvider, "__call__", original)
    assert main([*ARGV, "--out", str(resumed)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["skipped"], summary["processed"], summary["entries"]) == (3, 3, {"depth": 6})
    assert _tree_bytes(resumed) == _tree_bytes(full)
    assert len(_tree_bytes(full)) == 7  # 6 maps + manifest

    assert main([*ARGV, "--out", str(resumed)]) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 6


def test_other_parameters_are_refused_unless_overwrite(tmp_path, capsys) -> None:
    out = tmp_path / "cache"
    assert main([*ARGV, "--out", str(out), "--limit", "2"]) == 0
    capsys.readouterr()
    assert main([*ARGV, "--out", str(out), "--limit", "2", "--sweeps", "1"]) == 2
    err = capsys.readouterr().err
    assert "'depth' was made by provider 'lidar'" in err
    assert "--overwrite" in err
    assert main([*ARGV, "--out", str(out), "--limit", "2", "--sweeps", "1", "--overwrite"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["processed"], summary["skipped"]) == (2, 0)
    entry = PseudoLabelCache(out).manifest()["products"]["depth"]
    assert entry["parameters"]["sweeps"] == 1
    assert entry["count"] == 2
    assert entry["complete"]


def _make_items(n: int) -> list[str]:
    return [f"samples/CAM_FRONT/{i}.jpg" for i in range(n)]


def test_run_resumable_counts_and_records(tmp_path) -> None:
    cache = PseudoLabelCache(tmp_path)
    spec = ProductSpec("depth", "const", "7", {"value": 2.5})
    cache.write_depth(_make_items(4)[1], np.ones((2, 3)))

    def process(rel: str) -> None:
        cache.write_depth(rel, np.full((2, 3), 2.5))

    stats = run_resumable(
        cache, [spec], _make_items(4), lambda r: cache.has("depth", r), process, progress=False
    )
    report = stats.as_dict()
    assert report.pop("images_per_s") > 0
    assert report == {
        "products": ["depth"],
        "total": 4,
        "processed": 3,
        "skipped": 1,
        "entries": {"depth": 4},
    }
    entry = cache.manifest()["products"]["depth"]
    assert (entry["provider"], entry["version"], entry["count"], entry["complete"]) == (
        "const",
        "7",
        4,
        True,
    )
    with pytest.raises(ValueError, match="unknown product"):
        ProductSpec("normals", "x", "1")
    with pytest.raises(PrepError, match="provider 'const'"):
        run_resumable(cache, [ProductSpec("depth", "other", "1")], [], bool, print, progress=False)
