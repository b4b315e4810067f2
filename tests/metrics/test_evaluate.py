"""``queryocc-eval`` end to end on the real Occ3D sample, and the benchmark entry point."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from queryocc_pl.bench import rayiou as bench_rayiou
from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.cli.evaluate import main
from queryocc_pl.metrics.occupancy_iou import occupancy_iou
from queryocc_pl.metrics.rayiou import rayiou

GT_ROOT = Path(__file__).resolve().parents[1] / "data/occ3d-sample/gts"
TOKEN = "29796060110c4163b07f06eff4af0753"
ORIGINS = [[0.98, 0.0, 1.84], [-6.5, 0.4, 1.86]]


def _gt() -> dict[str, np.ndarray]:
    with np.load(GT_ROOT / "scene-1077" / TOKEN / "labels.npz") as data:
        return {k: data[k] for k in data.files}


def _make_inputs(tmp_path: Path, pred: np.ndarray, key: str = "pred") -> tuple[Path, Path]:
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir(exist_ok=True)
    np.savez_compressed(pred_dir / f"{TOKEN}.npz", **{key: pred})
    origins = tmp_path / "origins.json"
    origins.write_text(json.dumps({TOKEN: ORIGINS}))
    return pred_dir, origins


def _run(tmp_path: Path, pred_dir: Path, origins: Path, *extra: str) -> tuple[int, dict]:
    out = tmp_path / "metrics.json"
    argv = ["--pred-dir", str(pred_dir), "--gt-root", str(GT_ROOT), "--origins", str(origins)]
    rc = main([*argv, "--out", str(out), *extra])
    return rc, (json.loads(out.read_text()) if out.exists() else {})


def test_ground_truth_as_prediction_is_perfect(tmp_path, capsys):
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"])
    rc, result = _run(tmp_path, pred_dir, origins)
    assert rc == 0
    assert result["num_samples"] == 1
    for key in ("mIoU", "IoU_geo", "RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "RayIoU_geo"):
        assert result[key] == 1.0
    assert result["per_class"]["car"] == {
        "IoU": 1.0,
        "RayIoU@1": 1.0,
        "RayIoU@2": 1.0,
        "RayIoU@4": 1.0,
    }
    # no bicycle in ground truth nor prediction: undefined, null (the NaN policy)
    assert result["per_class"]["bicycle"] == {
        "IoU": None,
        "RayIoU@1": None,
        "RayIoU@2": None,
        "RayIoU@4": None,
    }
    assert result["per_class"]["manmade"]["RayIoU@1"] == 1.0
    assert result["bad_samples"] == 0  # no predict_report.json in the folder
    assert result["source"] == {
        "command": "eval",
        "pred_dir": str(pred_dir),
        "gt_root": str(GT_ROOT),
        "num_ground_truth": 1,
        "predict_report": None,  # a folder made by hand: not reconciled
        "reconciliation": None,
        "scored_tokens": [TOKEN],
    }
    printed = capsys.readouterr().out
    assert "driveable_surface" in printed
    assert "RayIoU@4" in printed
    assert any(line.split()[:3] == ["bicycle", "|", "-"] for line in printed.splitlines())


@pytest.mark.parametrize("protocol", ["occ3d", "self_supervised"])
def test_perturbed_prediction_matches_the_metric_functions(tmp_path, protocol):
    labels = _gt()
    pred = np.roll(labels["semantics"], shift=2, axis=0)
    pred_dir, origins = _make_inputs(tmp_path, pred, key="arr_0")
    rc, result = _run(tmp_path, pred_dir, origins, "--protocol", protocol)
    assert rc == 0
    p, g = torch.from_numpy(pred)[None], torch.from_numpy(labels["semantics"])[None]
    voxel = occupancy_iou(
        p, g, torch.from_numpy(labels["mask_camera"].astype(bool))[None], protocol
    )
    eval_classes = (
        None if protocol == "occ3d" else (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 14, 15, 16)
    )
    rays = rayiou(p, g, [torch.tensor(ORIGINS, dtype=torch.float64)], eval_classes=eval_classes)
    assert result["protocol"] == protocol
    assert result["mIoU"] == pytest.approx(float(voxel["mIoU"]), abs=1e-12)
    assert result["RayIoU"] == pytest.approx(float(rays["RayIoU"]), abs=1e-12)
    assert 0.0 < result["RayIoU@1"] < result["RayIoU@4"] < 1.0
    assert 0.0 < result["mIoU"] < 1.0
    for j, key in enumerate(("RayIoU@1", "RayIoU@2", "RayIoU@4")):
        for c, name in enumerate(OCC3D_CLASS_NAMES[:17]):
            value = result["per_class"][name][key]
            expected = float(rays["per_class"][j, c])
            if protocol == "self_supervised" and name in ("others", "other_flat"):
                assert value is None  # not scored by the protocol
            elif np.isnan(expected):
                assert value is None
            else:
                assert value == expected, (name, key)
    assert result["per_class"]["free"]["RayIoU@1"] is None


def test_prediction_without_ground_truth_is_an_error(tmp_path, capsys):
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"])
    np.savez(pred_dir / "deadbeef.npz", pred=_gt()["semantics"])
    rc, _ = _run(tmp_path, pred_dir, origins)
    assert rc == 2
    assert "1 prediction(s) have no ground truth" in capsys.readouterr().err


def test_malformed_prediction_and_origins_are_errors(tmp_path, capsys):
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"], key="logits")
    assert _run(tmp_path, pred_dir, origins)[0] == 2
    err = capsys.readouterr().err
    assert f"{TOKEN}.npz" in err
    assert "expected one of the keys ['pred', 'arr_0', 'semantics']" in err
    shutil.rmtree(pred_dir)
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"][:100])
    assert _run(tmp_path, pred_dir, origins)[0] == 2
    assert "expected (200, 200, 16)" in capsys.readouterr().err
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"])
    origins.write_text(json.dumps({TOKEN: [[1.0, 2.0]]}))
    assert _run(tmp_path, pred_dir, origins)[0] == 2
    assert "expected (k, 3)" in capsys.readouterr().err
    origins.write_text(json.dumps({"other": ORIGINS}))
    assert _run(tmp_path, pred_dir, origins)[0] == 2
    assert f"no entry for {TOKEN}" in capsys.readouterr().err


def _eval_script() -> str:
    script = Path(sys.executable).parent / "queryocc-eval"
    found = str(script) if script.is_file() else shutil.which("queryocc-eval")
    assert found, "queryocc-eval is not installed beside the test interpreter nor on PATH"
    return found


@pytest.mark.parametrize(
    ("array", "expected"),
    [
        # z-first: the same number of voxels, which reshaping scored as 0.49 % mIoU with exit 0
        (np.full((16, 200, 200), 17, dtype=np.uint8), "has shape (16, 200, 200), expected"),
        (np.full((200, 200, 16), 17.0, dtype=np.float32), "has dtype float32, expected integer"),
    ],
    ids=["z-first", "float"],
)
def test_the_script_refuses_a_wrong_prediction_array(tmp_path, array, expected, capsys):
    """In-process ``main`` (the console script's exit status: ``tests/cli/test_exit_status.py``)."""
    pred_dir, _ = _make_inputs(tmp_path, array)
    out = tmp_path / "metrics.json"
    argv = ["--pred-dir", str(pred_dir), "--gt-root", str(GT_ROOT), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert "Traceback" not in err
    assert lines[-1].startswith("queryocc-eval: error: ")
    assert str(pred_dir / f"{TOKEN}.npz") in lines[-1]
    assert "key 'pred'" in lines[-1]
    assert expected in lines[-1]
    assert not out.exists()


def test_flat_prediction_is_refused_not_reshaped(tmp_path, capsys):
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"].reshape(-1), key="semantics")
    assert _run(tmp_path, pred_dir, origins)[0] == 2
    err = capsys.readouterr().err
    assert "key 'semantics' has shape (640000,), expected (200, 200, 16)" in err


def test_temp_files_of_an_atomic_write_are_not_predictions(tmp_path):
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"])
    np.savez(pred_dir / f".{TOKEN}.npz.1a2b3c4d.tmp.npz", pred=_gt()["semantics"])
    rc, result = _run(tmp_path, pred_dir, origins)
    assert rc == 0
    assert result["num_samples"] == 1


def test_bad_tokens_come_from_the_folders_predict_report(tmp_path, capsys):
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"])
    report = {"num_samples": 1, "bad_samples": 2, "bad_tokens": ["tokB", "tokA"]}
    (pred_dir / "predict_report.json").write_text(json.dumps(report))
    rc, result = _run(tmp_path, pred_dir, origins)
    assert rc == 0
    assert (result["num_samples"], result["bad_samples"]) == (1, 2)
    assert result["bad_tokens"] == ["tokA", "tokB"]
    (pred_dir / "predict_report.json").write_text("{}")
    assert _run(tmp_path, pred_dir, origins)[0] == 2
    assert "predict_report.json: not a predict report" in capsys.readouterr().err


def test_unwritable_metrics_file_is_a_one_line_error(tmp_path, capsys):
    pred_dir, origins = _make_inputs(tmp_path, _gt()["semantics"])
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    argv = ["--pred-dir", str(pred_dir), "--gt-root", str(GT_ROOT), "--origins", str(origins)]
    assert main([*argv, "--out", str(blocker / "metrics.json")]) == 2
    last_line = capsys.readouterr().err.strip().splitlines()[-1]
    assert last_line == f"queryocc-eval: error: [Errno 20] Not a directory: '{blocker}'"


def test_bench_reports_timing():
    parser = argparse.ArgumentParser()
    bench_rayiou.add_arguments(parser)
    result = bench_rayiou.run(parser.parse_args(["--samples", "1", "--origins", "1"]))
    assert result["rays_per_sample"] == 14040
    assert result["device"] == "cpu"
    assert result["ms_per_sample"] > 0
    assert 0.0 < result["RayIoU"] < 1.0


NUSCENES_MINI = Path(__file__).resolve().parents[1] / "data/nuscenes-mini-1sample"
MINI_TOKEN = "ca9a282c9e77460f8360f564131a8af5"


@pytest.mark.skipif(not NUSCENES_MINI.is_dir(), reason="needs tests/data/nuscenes-mini-1sample")
def test_origins_from_nuscenes_metadata(tmp_path):
    # The Occ3D sample's labels filed under the mini keyframe's token: only the plumbing counts.
    gt_root = tmp_path / "gts"
    (gt_root / "scene-0061" / MINI_TOKEN).mkdir(parents=True)
    shutil.copy(GT_ROOT / "scene-1077" / TOKEN / "labels.npz", gt_root / "scene-0061" / MINI_TOKEN)
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    np.savez(pred_dir / f"{MINI_TOKEN}.npz", semantics=_gt()["semantics"])
    out = tmp_path / "metrics.json"
    argv = ["--pred-dir", str(pred_dir), "--gt-root", str(gt_root), "--out", str(out)]
    argv += ["--nuscenes-dataroot", str(NUSCENES_MINI), "--nuscenes-version", "v1.0-mini"]
    assert main(argv) == 0
    result = json.loads(out.read_text())
    assert result["RayIoU"] == 1.0
    assert result["mIoU"] == 1.0
