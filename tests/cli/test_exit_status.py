"""The console scripts exit 0 on a real (tiny) run and non-zero, in one line, on failure.

Each script of ``[project.scripts]`` (but ``queryocc-cli``, tested with LightningCLI) runs once as
a subprocess, as a shell or a job scheduler sees it, on a handled failure: the exit status is the
one its ``main`` returns and the message an error line, not a Python traceback. The cheap
successes and the other failures call the same ``main`` in-process (what the console script
runs, without its ~7 s of imports).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

from queryocc_pl.cli.bench import main as bench_main
from queryocc_pl.cli.evaluate import main as eval_main
from queryocc_pl.cli.export import main as export_main
from queryocc_pl.cli.import_bag import main as import_main
from queryocc_pl.cli.prep import main as prep_main
from queryocc_pl.cli.viz import main as viz_main
from simtown.cli import main as sim_main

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


def _assert_handled_failure(proc: subprocess.CompletedProcess[str], message: str) -> None:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stdout + proc.stderr
    assert message in proc.stderr.strip().splitlines()[-1]


def _call(
    main: Callable[[list[str]], int], argv: list[str | Path], capsys: pytest.CaptureFixture[str]
) -> tuple[int, str, str]:
    """``main(argv)`` in-process: (its return value, stdout, stderr)."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _assert_success(result: tuple[int, str, str]) -> None:
    code, _, err = result
    assert code == 0, err[-2000:]
    assert "Traceback" not in err


def test_queryocc_bench(capsys: pytest.CaptureFixture[str]) -> None:
    tiny = ["--frames", "1", "--points-per-frame", "200", "--queries", "200", "--repeats", "1"]
    result = _call(bench_main, ["queries", *tiny, "--map-size", "64", "36"], capsys)
    _assert_success(result)
    measured = json.loads(result[1])
    assert measured["frames"] == 1
    assert measured["ms_per_sample"] > 0
    with pytest.raises(SystemExit) as exit_info:
        bench_main(["queries", "--repeats", "two"])
    assert exit_info.value.code == 2
    assert "argument --repeats: invalid int value: 'two'" in capsys.readouterr().err
    assert bench_main(["rayiou", "--samples", "0"]) == 2
    assert "--samples must be >= 1, got 0" in capsys.readouterr().err
    proc = _run("queryocc-bench", "queries", "--repeats", "0")  # torch, not torchmetrics: ~4 s
    _assert_handled_failure(proc, "--repeats must be >= 1, got 0")
    assert proc.returncode == 2


def test_queryocc_eval(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with np.load(OCC3D_GT / "scene-1077" / OCC3D_TOKEN / "labels.npz") as labels:
        semantics = labels["semantics"]
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    np.savez_compressed(pred_dir / f"{OCC3D_TOKEN}.npz", pred=semantics)
    out = tmp_path / "metrics.json"
    _assert_success(
        _call(eval_main, ["--pred-dir", pred_dir, "--gt-root", OCC3D_GT, "--out", out], capsys)
    )
    assert json.loads(out.read_text())["mIoU"] == 1.0
    proc = _run("queryocc-eval", "--pred-dir", tmp_path / "missing", "--gt-root", OCC3D_GT)
    _assert_handled_failure(proc, f"--pred-dir {tmp_path / 'missing'}: not a folder")
    assert proc.returncode == 2


def test_queryocc_sim(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tiny = ["--scenes", "1", "--frames", "1", "--val-scenes", "0", "--image-size", "64", "36"]
    tiny += ["--lidar-azimuth-steps", "64", "--workers", "1"]
    _assert_success(_call(sim_main, ["--out", tmp_path / "simtown", *tiny], capsys))
    assert (tmp_path / "simtown" / "splits.json").is_file()
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    proc = _run("queryocc-sim", "--out", blocker / "simtown", *tiny)
    _assert_handled_failure(proc, f"--out {blocker / 'simtown'}: lies below the file {blocker}")
    assert proc.returncode == 2


@pytest.mark.skipif(not NUSCENES_SAMPLE.is_dir(), reason="needs tests/data/nuscenes-mini-1sample")
def test_queryocc_prep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cache = tmp_path / "cache"
    argv = ["depth", "--provider", "lidar", "--dataroot", NUSCENES_SAMPLE, "--version"]
    result = _call(
        prep_main, [*argv, "v1.0-mini", "--limit", "1", "--out", cache, "--no-progress"], capsys
    )
    _assert_success(result)
    assert json.loads(result[1])["processed"] == 1
    assert (cache / "manifest.json").is_file()
    proc = _run("queryocc-prep", "frequencies", "--cache", cache)  # depth only, no semantics
    _assert_handled_failure(proc, "no semantics entries")
    assert proc.returncode == 2


def test_queryocc_export(tmp_path: Path) -> None:
    """The console script's run of ``queryocc-export run`` (onnxruntime and NumPy only, no
    torch import: about a second) on a folder that holds no export; the export itself and
    ``check`` are tests/deploy's."""
    proc = _run(
        "queryocc-export",
        "run",
        "--model",
        tmp_path,
        "--dataroot",
        tmp_path,
        "--split",
        "val",
        "--out",
        tmp_path,
    )
    _assert_handled_failure(proc, "not an export folder")
    assert proc.returncode == 2


def _cli_version(argv: list[str]) -> int:
    from queryocc_pl.cli.main import cli_main

    cli_main(argv)
    return 0


@pytest.mark.parametrize(
    ("name", "main"),
    [
        ("queryocc-cli", _cli_version),
        ("queryocc-bench", bench_main),
        ("queryocc-eval", eval_main),
        ("queryocc-export", export_main),
        ("queryocc-import", import_main),
        ("queryocc-prep", prep_main),
        ("queryocc-sim", sim_main),
        ("queryocc-viz", viz_main),
    ],
)
def test_every_script_prints_its_version(
    name: str, main: Callable[[list[str]], int], capsys: pytest.CaptureFixture[str]
) -> None:
    """In-process, ``sys.argv[0]`` the script's path as when the console script runs."""
    from queryocc_pl import __version__

    with (
        mock.patch.object(sys, "argv", [str(Path(sys.executable).parent / name)]),
        pytest.raises(SystemExit) as exit_info,
    ):
        main(["--version"])
    assert exit_info.value.code in (0, None)
    assert capsys.readouterr().out.strip() == f"{name} {__version__} (queryocc_pl)"
