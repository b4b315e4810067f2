"""Lidar-segmentation evaluation through the shipped demo config and the console scripts.

The suite's checkpoint of ``configs/demo.yaml`` on a tiny simtown (which writes
nuScenes-lidarseg): ``queryocc-cli test --data.init_args.lidarseg=true`` scores the model and the
pseudo-labels at the keyframes' lidar points into ``test_metrics.json``; ``queryocc-cli predict``
with the same option writes per-point ids; ``queryocc-eval lidarseg`` scores those files against
the label files read through the devkit and must agree with the test run. ``test``, ``predict``
and the scoring run in-process (``cli_main``, ``queryocc-eval``'s ``main``); the console script
``queryocc-eval lidarseg`` runs once, for its exit status and one-line error.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from shipped_runs import cli_in_process, demo_csv_args, run_cli

from queryocc_pl.cli.evaluate import main as eval_main
from queryocc_pl.lidarseg_labels import lidarseg_train_table, read_lidarseg_bin


@pytest.fixture(scope="module")
def runs(
    simtown_root: Path, demo_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("lidarseg")
    option = "--data.init_args.lidarseg=true"
    _, test_stdout = cli_in_process(
        [
            "test",
            *demo_csv_args(simtown_root, out / "test"),
            f"--ckpt_path={demo_checkpoint}",
            option,
        ]
    )
    pred_dir = out / "pred"
    cli_in_process(
        [
            "predict",
            *demo_csv_args(simtown_root, out / "predict"),
            f"--ckpt_path={demo_checkpoint}",
            option,
            f"--trainer.callbacks.output_dir={pred_dir}",
        ]
    )
    (report,) = (out / "test").rglob("test_metrics.json")
    return {"report": report, "pred_dir": pred_dir, "out": out, "test_stdout": test_stdout}


def test_test_run_reports_model_and_pseudo_label_scores(runs: dict[str, Path]) -> None:
    lidarseg = json.loads(runs["report"].read_text())["lidarseg"]
    model, pseudo = lidarseg["model"], lidarseg["pseudo_labels"]
    assert model["num_points"] == pseudo["num_points"] > 10_000
    assert model["coverage"] == 1.0  # the model answers at every point
    # simtown's pseudo-labels are the renderer's classes: right wherever a camera sees the point
    assert 0.3 < pseudo["coverage"] < 1.0
    assert pseudo["accuracy"] / pseudo["coverage"] > 0.9
    for scores in (model, pseudo):
        assert np.asarray(scores["confusion"]).sum() == scores["num_points"]
        assert scores["recall"] == pytest.approx(scores["accuracy"])
    assert "lidar segmentation" in runs["test_stdout"]


def test_predict_writes_per_point_ids_aligned_with_the_sweep(
    runs: dict[str, Path], simtown_root: Path
) -> None:
    nusc = NuScenes(version="v1.0-simtown", dataroot=str(simtown_root), verbose=False)
    table = lidarseg_train_table(nusc.lidarseg_idx2name_mapping)
    files = {r["sample_data_token"]: r["filename"] for r in nusc.lidarseg}
    paths = sorted(runs["pred_dir"].glob("*.npz"))
    assert paths
    for path in paths:
        sd_token = nusc.get("sample", path.stem)["data"]["LIDAR_TOP"]
        with np.load(path) as data:
            assert data["pred"].shape == (200, 200, 16)
            model, pseudo = data["lidarseg"], data["lidarseg_pseudo"]
        labels = table[read_lidarseg_bin(simtown_root / files[sd_token], len(model))]
        assert model.dtype == pseudo.dtype == np.uint8
        assert model.max() < 15  # always a class
        seen = pseudo != 255
        assert (pseudo[seen & (labels >= 0)] == labels[seen & (labels >= 0)]).mean() > 0.9


def test_eval_lidarseg_agrees_with_the_test_run(
    runs: dict[str, Path], simtown_root: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = runs["out"] / "eval.json"
    code = eval_main(
        [
            "lidarseg",
            f"--pred-dir={runs['pred_dir']}",
            f"--nuscenes-dataroot={simtown_root}",
            "--nuscenes-version=v1.0-simtown",
            f"--out={out}",
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert "per-class IoU" in capsys.readouterr().out
    evaluated = json.loads(out.read_text())["lidarseg"]
    tested = json.loads(runs["report"].read_text())["lidarseg"]
    for source in ("model", "pseudo_labels"):
        assert evaluated[source]["confusion"] == tested[source]["confusion"], source
        assert evaluated[source]["IoU"] == pytest.approx(tested[source]["IoU"])


def test_eval_lidarseg_errors_name_the_file(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as help_exit:
        eval_main(["lidarseg", "--help"])
    assert help_exit.value.code == 0
    assert "--nuscenes-dataroot" in capsys.readouterr().out
    bad = tmp_path / "pred"
    bad.mkdir()
    np.savez(bad / "sometoken.npz", pred=np.zeros((200, 200, 16), np.uint8))
    no_lidarseg = run_cli(
        ["lidarseg", f"--pred-dir={bad}", f"--nuscenes-dataroot={tmp_path}"],
        script="queryocc-eval",
    )
    assert no_lidarseg.returncode == 2
    assert "lidarseg.json" in no_lidarseg.stderr
    assert len(no_lidarseg.stderr.strip().splitlines()) == 1
