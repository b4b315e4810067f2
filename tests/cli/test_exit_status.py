"""The installed console scripts exit 0 on a real (tiny) run and non-zero, in one line, on failure.

Each script of ``[project.scripts]`` (but ``queryocc-cli``, tested with LightningCLI) runs as a
subprocess, as a shell or a job scheduler sees it, once on a cheap success and once on a handled
failure, whose message must be an error line, not a Python traceback.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
OCC3D_GT = DATA / "occ3d-sample" / "gts"
OCC3D_TOKEN = "29796060110c4163b07f06eff4af0753"
NUSCENES_SAMPLE = DATA / "nuscenes-mini-1sample"


def _run(name: str, *argv: str | Path) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).parent / name
    found = str(script) if script.is_file() else shutil.which(name)
    assert found, f"{name} is not installed beside the test interpreter nor on PATH"
    env = {**os.environ, "WANDB_MODE": "offline", "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [found, *map(str, argv)], capture_output=True, text=True, timeout=180, env=env
    )


def _assert_success(proc: subprocess.CompletedProcess[str]) -> None:
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def _assert_handled_failure(proc: subprocess.CompletedProcess[str], message: str) -> None:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stdout + proc.stderr
    assert message in proc.stderr.strip().splitlines()[-1]


def test_queryocc_bench() -> None:
    tiny = ["--frames", "1", "--points-per-frame", "200", "--queries", "200", "--repeats", "1"]
    proc = _run("queryocc-bench", "queries", *tiny, "--map-size", "64", "36")
    _assert_success(proc)
    result = json.loads(proc.stdout)
    assert result["frames"] == 1
    assert result["ms_per_sample"] > 0
    proc = _run("queryocc-bench", "queries", "--repeats", "two")
    _assert_handled_failure(proc, "argument --repeats: invalid int value: 'two'")
    assert proc.returncode == 2
    proc = _run("queryocc-bench", "rayiou", "--samples", "0")
    _assert_handled_failure(proc, "--samples must be >= 1, got 0")


def test_queryocc_eval(tmp_path: Path) -> None:
    with np.load(OCC3D_GT / "scene-1077" / OCC3D_TOKEN / "labels.npz") as labels:
        semantics = labels["semantics"]
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    np.savez_compressed(pred_dir / f"{OCC3D_TOKEN}.npz", pred=semantics)
    out = tmp_path / "metrics.json"
    proc = _run("queryocc-eval", "--pred-dir", pred_dir, "--gt-root", OCC3D_GT, "--out", out)
    _assert_success(proc)
    assert json.loads(out.read_text())["mIoU"] == 1.0
    proc = _run("queryocc-eval", "--pred-dir", tmp_path / "missing", "--gt-root", OCC3D_GT)
    _assert_handled_failure(proc, f"--pred-dir {tmp_path / 'missing'}: not a folder")
    assert proc.returncode == 2


def test_queryocc_sim(tmp_path: Path) -> None:
    tiny = ["--scenes", "1", "--frames", "1", "--val-scenes", "0", "--image-size", "64", "36"]
    tiny += ["--lidar-azimuth-steps", "64", "--workers", "1"]
    proc = _run("queryocc-sim", "--out", tmp_path / "simtown", *tiny)
    _assert_success(proc)
    assert (tmp_path / "simtown" / "splits.json").is_file()
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    proc = _run("queryocc-sim", "--out", blocker / "simtown", *tiny)
    _assert_handled_failure(proc, f"--out {blocker / 'simtown'}: lies below the file {blocker}")
    assert proc.returncode == 2


@pytest.mark.skipif(not NUSCENES_SAMPLE.is_dir(), reason="needs tests/data/nuscenes-mini-1sample")
def test_queryocc_prep(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    argv = ["depth", "--provider", "lidar", "--dataroot", NUSCENES_SAMPLE, "--version"]
    proc = _run(
        "queryocc-prep", *argv, "v1.0-mini", "--limit", "1", "--out", cache, "--no-progress"
    )
    _assert_success(proc)
    assert json.loads(proc.stdout)["processed"] == 1
    assert (cache / "manifest.json").is_file()
    proc = _run("queryocc-prep", "frequencies", "--cache", cache)  # depth only, no semantics
    _assert_handled_failure(proc, "no semantics entries")
    assert proc.returncode == 2


@pytest.mark.parametrize(
    "name", ["queryocc-cli", "queryocc-bench", "queryocc-eval", "queryocc-prep", "queryocc-sim"]
)
def test_every_script_prints_its_version(name: str) -> None:
    from queryocc_pl import __version__

    proc = _run(name, "--version")
    _assert_success(proc)
    assert proc.stdout.strip() == f"{name} {__version__} (queryocc_pl)"
