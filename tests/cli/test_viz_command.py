"""``queryocc-viz`` with a config: frustums from the samples' calibration, the supervision the
config's datamodule builds, the prediction of a checkpoint on the Occ3D grid and on a finer one
at another time; the scene a prediction folder alone picks; and its argument checks."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import lightning
import numpy as np
import pytest
import torch

from queryocc_pl.callbacks.prediction_writer import write_prediction_file
from queryocc_pl.cli import viz as viz_command
from queryocc_pl.cli.viz import main
from queryocc_pl.cli.viz_inputs import (
    fine_grid,
    load_config_objects,
    natural_key,
    predict_sample,
    scene_dataset,
    select_keyframes,
)
from queryocc_pl.formats.occ3d import load_occ3d_labels
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID, VoxelGrid
from queryocc_pl.viz.scene_page import DRAWN_CLASSES

DEMO = str(Path(__file__).parents[2] / "configs" / "demo.yaml")


def _overrides(root: Path) -> list[str]:
    args = [
        f"data.init_args.dataroot={root}",
        "data.init_args.prepare_simtown=null",
        "data.init_args.supervision.n_queries=4096",
        "data.init_args.supervision.points_per_frame=2000",
    ]
    return [a for pair in zip(["--set"] * len(args), args, strict=True) for a in pair]


def _scene_data(html: Path) -> dict:
    text = html.read_text()
    match = re.search(r'<script type="application/json" id="queryocc-scene">(.*?)</script>', text)
    assert match
    return json.loads(match.group(1))


@pytest.fixture(scope="module")
def checkpoint(simtown_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A Lightning checkpoint of the demo config's (untrained) model."""
    from queryocc_pl.cli.main import cli_main
    from queryocc_pl.model.pretrained import skip_pretrained_weights

    with skip_pretrained_weights():
        module = cli_main([f"--config={DEMO}", "--trainer.logger=false"], run=False).model
    path = tmp_path_factory.mktemp("ckpt") / "demo.ckpt"
    torch.save(
        {
            "state_dict": module.state_dict(),
            "hyper_parameters": dict(module.hparams),
            "pytorch-lightning_version": lightning.__version__,
        },
        path,
    )
    return path


@pytest.mark.slow
def test_config_supervision_and_a_fine_field_at_another_time(
    simtown_root: Path, checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The whole command: 5.1M queries of the field at 0.2 m (``slow``; ``make test`` checks
    the same wiring with the field's answer replaced, and the field path on a part of the grid,
    below)."""
    out = tmp_path / "scene.html"
    argv = ["--config", DEMO, *_overrides(simtown_root), "--gt-root", str(simtown_root / "gts")]
    argv += ["--ckpt", str(checkpoint), "--fine-factor", "2", "--time-s", "0.5"]
    argv += ["--supervision", "--keyframes", "1", "--out", str(out)]
    assert main(argv) == 0
    assert "scene-0000, 1 keyframe(s), panels gt+pred+supervision" in capsys.readouterr().out
    data = _scene_data(out)
    assert len(data["frames"]) == 1
    frame = data["frames"][0]["traces"]
    # the prediction: the continuous field queried at 0.2 m voxels, at t = 0.5 s
    assert data["grids"]["pred"] == {"lower": [-40.0, -40.0, -1.0], "size": 0.2,
                                     "shape": [400, 400, 32]}  # fmt: skip
    assert "prediction at t = 0.5 s, voxels 0.2 m" in data["frames"][0]["title"]
    pred_faces = frame[len(DRAWN_CLASSES) + 2 : 2 * len(DRAWN_CLASSES) + 2]
    assert {f["quads"]["grid"] for f in pred_faces} == {"pred"}
    names = [t["name"] for t in data["traces"]]
    # the frustums of the first panel: 6 cameras x 8 segments, 3 points per segment
    frustums = frame[names.index("camera frustums")]
    assert len(frustums["x"]) == 6 * 8 * 3
    # the supervision panel: both kinds of queries, pseudo points (the demo's source), origins
    sup = len(DRAWN_CLASSES) * 2 + 4
    groups = [t["legendgroup"] for t in data["traces"][sup : sup + 5]]
    assert groups == ["positives", "negatives", "pseudo_points", "lidar_points", "origins"]
    positives, negatives, pseudo, lidar, origins = frame[sup : sup + 5]
    assert positives["x"]["bdata"]
    assert negatives["x"]["bdata"]
    assert pseudo["x"]["bdata"]
    assert lidar["x"]["bdata"] == ""  # the demo trains on pseudo points only
    n_origins = len(base64.b64decode(origins["x"]["bdata"])) // 4  # float32
    assert n_origins == 3 * 6  # the 6 cameras of each of the 3 frames (offsets -1, 0, 1)


def test_the_fine_field_and_the_time_reach_the_model_and_the_page(
    simtown_root: Path,
    checkpoint: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``--fine-factor 2 --time-s 0.5``: the model is asked for the 0.2 m grid at t = 0.5 s and
    the page draws its answer on that grid (the answer is a stand-in here: 5.1M real queries
    take half a minute on 2 cores; the slow test above runs them)."""
    asked: list[tuple[object, float]] = []

    def stand_in(model, sample, grid, time_s, device):
        asked.append((grid, time_s))
        labels = np.full(grid.shape, 17, dtype=np.uint8)
        labels[100:300, 180:220, 8] = 4  # a car slab, 0.2 m voxels
        return labels

    monkeypatch.setattr(viz_command, "predict_sample", stand_in)
    out = tmp_path / "scene.html"
    argv = ["--config", DEMO, *_overrides(simtown_root), "--gt-root", str(simtown_root / "gts")]
    argv += ["--ckpt", str(checkpoint), "--fine-factor", "2", "--time-s", "0.5"]
    argv += ["--keyframes", "1", "--out", str(out)]
    assert main(argv) == 0
    assert "scene-0000, 1 keyframe(s), panels gt+pred" in capsys.readouterr().out
    assert asked == [(fine_grid(2), 0.5)]
    data = _scene_data(out)
    assert data["grids"]["pred"] == {"lower": [-40.0, -40.0, -1.0], "size": 0.2,
                                     "shape": [400, 400, 32]}  # fmt: skip
    assert "prediction at t = 0.5 s, voxels 0.2 m" in data["frames"][0]["title"]
    frame = data["frames"][0]["traces"]
    pred_faces = frame[len(DRAWN_CLASSES) + 2 : 2 * len(DRAWN_CLASSES) + 2]
    assert {f["quads"]["grid"] for f in pred_faces} == {"pred"}
    assert sum(bool(f["quads"]["cells"]["bdata"]) for f in pred_faces) == 1  # the car slab only


def test_the_field_on_a_part_of_the_occ3d_grid_equals_the_models_voxel_prediction(
    simtown_root: Path, checkpoint: Path
) -> None:
    """``predict_sample``'s field path (centres of any grid, a time column, the threshold, the
    class map, the reshape) on the first 50 x 50 x 16 Occ3D voxels gives the labels the model's
    own ``predict_voxels`` (what ``predict`` writes) gives there."""
    sets = [a for a in _overrides(simtown_root) if a != "--set"]
    datamodule, model = load_config_objects([DEMO], sets, str(checkpoint), "cpu")
    data = scene_dataset(datamodule, None, "val")
    sample = data.dataset[0]
    part = VoxelGrid(lower_m=OCC3D_GRID.lower_m, voxel_size_m=OCC3D_GRID.voxel_size_m,
                     shape=(50, 50, 16))  # fmt: skip
    field = predict_sample(model, sample, part, 0.0, "cpu")
    whole = predict_sample(model, sample, OCC3D_GRID, 0.0, "cpu")  # predict_voxels
    assert field.shape == (50, 50, 16)
    assert field.dtype == np.uint8
    np.testing.assert_array_equal(field, whole[:50, :50, :])
    assert len(np.unique(whole)) > 1  # not a constant answer that any path would match


def test_argument_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = ["--out", str(tmp_path / "x.html")]
    for argv, message in [
        (out, "nothing to show"),
        (["--supervision", *out], "need --config"),
        (["--gt-root", str(tmp_path), "--time-s", "1", *out], "need --ckpt"),
        (["--config", str(tmp_path / "none.yaml"), "--supervision", *out], "none.yaml: file not"),
    ]:
        assert main(argv) == 2
        assert message in capsys.readouterr().err
    assert select_keyframes("1:", 3) == [1, 2]
    assert select_keyframes("0,2", 3) == [0, 2]
    with pytest.raises(ValueError, match=r"positions in 0\.\.2"):
        select_keyframes("5", 3)
    assert fine_grid(2).shape == (400, 400, 32)
    assert np.isclose(fine_grid(2).voxel_size_m, 0.2)


def test_a_prediction_folder_picks_the_first_scene_it_has_predictions_of(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Predictions of the second scene only: without ``--scene`` the page shows that scene, not
    the ground truth's first; predictions of no ground-truth scene are one clear error."""
    gt_root = simtown_root / "gts"
    scenes = sorted((p for p in gt_root.iterdir() if p.is_dir()), key=lambda p: natural_key(p.name))
    assert [p.name for p in scenes] == ["scene-0000", "scene-0001"]
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    for labels in sorted(scenes[1].glob("*/labels.npz")):
        semantics = load_occ3d_labels(labels)["semantics"]
        write_prediction_file(pred_dir / f"{labels.parent.name}.npz", semantics)
    argv = ["--gt-root", str(gt_root), "--pred-dir", str(pred_dir)]
    assert main([*argv, "--out", str(tmp_path / "scene.html")]) == 0
    assert "scene-0001, 4 keyframe(s), panels gt+pred" in capsys.readouterr().out
    frames = _scene_data(tmp_path / "scene.html")["frames"]
    assert {f["token"] for f in frames} == {p.stem for p in pred_dir.glob("*.npz")}
    assert frames[0]["title"].startswith("scene-0001: keyframe 1/4, ")

    elsewhere = tmp_path / "elsewhere"  # predictions of another dataset's samples
    elsewhere.mkdir()
    write_prediction_file(elsewhere / "token-of-another-dataset.npz", semantics)
    argv = ["--gt-root", str(gt_root), "--pred-dir", str(elsewhere)]
    assert main([*argv, "--out", str(tmp_path / "other.html")]) == 2
    err = capsys.readouterr().err
    assert (
        f"queryocc-viz: error: --pred-dir: no scene of --gt-root {gt_root} has a prediction: "
        "none of its 2 scene(s) (scene-0000, scene-0001) holds one of the 1 predicted tokens "
        "(e.g. token-of-another-dataset)"
    ) in err
    assert not (tmp_path / "other.html").exists()
