"""The torch-free runtime: its inputs equal the dataset's bit for bit, it runs with torch blocked,
and it writes ``predict``'s files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from queryocc_pl.cli.export import main as export_main
from queryocc_pl.data.base_datamodule import spread_items
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.deploy import runtime
from queryocc_pl.deploy.sidecar import DeploySidecar
from queryocc_pl.formats.nuscenes_splits import split_scenes
from queryocc_pl.metrics.report import PREDICT_REPORT_NAME

#: block torch (and what would bring it) before anything of the package is imported
_NO_TORCH = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError(f"torch is blocked in this test ({name})")
sys.meta_path.insert(0, _Block())
from queryocc_pl.cli.export import main
code = main(sys.argv[1:])
assert not any(m == "torch" or m.startswith("torch.") for m in sys.modules), "torch imported"
raise SystemExit(code)
"""


def _nuscenes_sidecar(tiny_export: Path, tmp_path: Path, image_hw: tuple[int, int]) -> Path:
    """A copy of the tiny export's sidecar with the nuScenes camera order and ``image_hw``."""
    data = json.loads((tiny_export / "deploy.json").read_text())
    data["cameras"] = list(runtime_cameras())
    data["image"].update(height_px=image_hw[0], width_px=image_hw[1])
    folder = tmp_path / "model"
    folder.mkdir()
    (folder / "deploy.json").write_text(json.dumps(data))
    for name in ("encoder.onnx", "decoder.onnx", "voxels.onnx"):
        (folder / name).symlink_to(tiny_export / name)
    return folder


def runtime_cameras() -> tuple[str, ...]:
    from queryocc_pl.data.nuscenes_index import NUSCENES_CAMERAS

    return NUSCENES_CAMERAS


@pytest.mark.slow  # the shared tiny export: ~50 s of 2 cores (make test-all)
def test_runtime_inputs_equal_the_datasets_bit_for_bit(
    simtown_root: Path, tiny_export: Path
) -> None:
    image_hw = (48, 96)  # from the 160x90 images: scale 0.6, a horizontal crop, the bottom kept
    datamodule = NuScenesDataModule(
        dataroot=str(simtown_root), version="v1.0-simtown", image_size=image_hw, num_workers=0
    )
    dataset = datamodule.build_dataset("val")
    data = json.loads((tiny_export / "deploy.json").read_text())
    data["cameras"] = list(runtime_cameras())
    data["image"].update(height_px=48, width_px=96)
    sidecar = DeploySidecar.from_mapping(data)
    scenes = split_scenes(simtown_root, "val")
    keyframes = runtime.read_keyframes(simtown_root, "v1.0-simtown", scenes, sidecar.cameras)
    assert [k.token for k in keyframes] == [k.token for k in dataset.index.keyframes]
    for i in (0, len(keyframes) - 1):
        sample = dataset[i]
        inputs = runtime.rig_inputs(keyframes[i], simtown_root, sidecar)
        assert np.array_equal(inputs["images"], sample.images.numpy())
        assert np.array_equal(inputs["intrinsics"], sample.intrinsics.numpy())
        assert np.array_equal(inputs["ego_SE3_cam"], sample.ego_SE3_cam.numpy())
        assert np.array_equal(inputs["cam_time_s"], sample.cam_time_s.numpy())
    assert runtime.spread(10, 4) == spread_items(10, 4)
    assert runtime.PREDICT_REPORT_NAME == PREDICT_REPORT_NAME


@pytest.mark.slow  # the shared tiny export: ~50 s of 2 cores (make test-all)
@torch.no_grad()
def test_run_without_torch_writes_predicts_files(
    simtown_root: Path, tiny_export: Path, tiny_module, tmp_path: Path
) -> None:
    model_dir = _nuscenes_sidecar(tiny_export, tmp_path, (32, 64))
    out = tmp_path / "preds"
    args = [
        "run",
        f"--model={model_dir}",
        f"--dataroot={simtown_root}",
        "--nuscenes-version=v1.0-simtown",
        "--split=val",
        "--max-samples=2",
        f"--out={out}",
    ]
    env = {**os.environ, "WANDB_MODE": "offline", "HF_HUB_OFFLINE": "1"}
    env.pop("QUERYOCC_TEST_JAXTYPING", None)  # the shape-check hook imports torch
    done = subprocess.run(
        [sys.executable, "-c", _NO_TORCH, *args], capture_output=True, text=True, env=env
    )
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads((out / PREDICT_REPORT_NAME).read_text())
    assert report["num_samples"] == 2
    assert report["bad_samples"] == 0
    assert len(report["tokens"]) == 2
    for token in report["tokens"]:
        with np.load(out / f"{token}.npz") as saved:
            assert sorted(saved.files) == ["pred"]
            pred = saved["pred"]
        assert pred.shape == (200, 200, 16)
        assert pred.dtype == np.uint8
        assert int(pred.max()) <= 17
    # the same labels as PyTorch's predict_voxels on the same inputs
    sidecar = DeploySidecar.read(model_dir)
    scenes = split_scenes(simtown_root, "val")
    keyframes = runtime.read_keyframes(simtown_root, "v1.0-simtown", scenes, sidecar.cameras)
    first = next(k for k in keyframes if k.token == report["tokens"][0])
    rig = {
        k: torch.from_numpy(v)[None]
        for k, v in runtime.rig_inputs(first, simtown_root, sidecar).items()
    }
    from queryocc_pl.deploy.graphs import SceneEncoderGraph, VoxelGridGraph

    bev = SceneEncoderGraph(tiny_module)(**rig)
    expected = VoxelGridGraph(tiny_module)(bev)[1][0].numpy()
    with np.load(out / f"{first.token}.npz") as saved:
        agreement = float((saved["pred"] == expected).mean())
    assert agreement >= 0.9999, agreement


def test_export_cli_input_errors_exit_2_naming_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.ckpt"
    code = export_main(["--config=configs/demo.yaml", f"--ckpt={missing}", f"--out={tmp_path}"])
    assert code == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"queryocc-export: error: --ckpt {missing}: file not found"]
    code = export_main(
        ["run", f"--model={tmp_path}", f"--dataroot={tmp_path}", "--split=val", f"--out={tmp_path}"]
    )
    assert code == 2
    assert "not an export folder" in capsys.readouterr().err
