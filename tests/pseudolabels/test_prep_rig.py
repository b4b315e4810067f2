"""``queryocc-prep`` on rig logs: a lens-distorted simtown export labelled from ``configs/rig.yaml``
(an overlay naming the root) and explicitly, read back by ``RigLogDataModule``; every label is
made on the undistorted image the rig-log dataset reads."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from vfm_cache_checks import assert_vfm_targets_from_cache

from queryocc_pl.cli import prep_dataset
from queryocc_pl.cli.prep import main
from queryocc_pl.data.image_transform import read_rgb
from queryocc_pl.data.rig_log_datamodule import RigLogDataModule
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels.dinov3 import Dinov3FeatureProvider, PcaBasis, load_dinov3
from queryocc_pl.pseudolabels.images import ImageRecord, PrepError, refuse_distorted
from queryocc_pl.supervision.config import SupervisionConfig
from simtown.config import SimConfig
from simtown.export_common import load_scene
from simtown.export_rig import export_rig

from .test_dinov3 import MODEL, TINY, _make_tiny_weights

RIG_YAML = Path(__file__).resolve().parents[2] / "configs" / "rig.yaml"
#: one scene of 2 keyframes, the nuScenes rig's 6 cameras (3 radial-tangential, 3 fisheye)
CONFIG = SimConfig(
    scenes=1, frames=2, seed=5, image_width=160, image_height=90, val_scenes=0,
    lidar_azimuth_steps=256,
)  # fmt: skip
N_CAMS = 6
VFM_ARGS = ["--model", MODEL, "--model-kwargs", json.dumps(TINY), "--dim", "4"]
VFM_ARGS += ["--pca-samples", "4", "--patches-per-image", "10", "--input-size", "32", "64"]
VFM_ARGS += ["--no-progress", "--device", "cpu"]
#: what the overlay changes in configs/rig.yaml's data block (a tiny, VFM-supervised loader)
INIT_ARGS: dict[str, Any] = {
    "image_size": [64, 128],
    "supervision": {
        "source": "lidar",
        "use_vfm": True,
        "use_semantics": False,
        "offsets": [0],
        "points_per_frame": 1500,
        "n_queries": 1024,
        "depth_stride": 8,
    },
}


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The distorted export (no cache at ``<root>/pseudolabels``) and the tiny ViT's weights."""
    base = tmp_path_factory.mktemp("prep-rig")
    root = export_rig(CONFIG, base / "rig", distorted=True)
    weights = base / "tiny-dinov3.pth"
    _make_tiny_weights(weights)
    return {"root": root, "weights": weights}


def _train_set(root: Path) -> tuple[RigLogDataModule, Any]:
    sup = INIT_ARGS["supervision"]
    datamodule = RigLogDataModule(
        str(root),
        image_size=tuple(INIT_ARGS["image_size"]),
        supervision=SupervisionConfig(**{**sup, "offsets": tuple(sup["offsets"])}),
        num_workers=0,
        pin_memory=False,
    )
    return datamodule, datamodule.build_dataset("train")


def test_vfm_from_the_rig_config_is_what_the_datamodule_reads(
    rig: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = rig["root"]
    overlay = tmp_path / "overlay.yaml"  # the data root and a tiny loader over configs/rig.yaml
    overlay.write_text(yaml.safe_dump({"data": {"init_args": {"root": str(root), **INIT_ARGS}}}))
    argv = ["vfm", "--config", str(RIG_YAML), "--config", str(overlay)]
    assert main([*argv, "--weights", str(rig["weights"]), *VFM_ARGS]) == 0
    summary = json.loads(capsys.readouterr().out)
    # 2 keyframes x 6 cameras (splits.json's empty val list left out), in the default cache
    assert summary["entries"] == {"vfm": 2 * N_CAMS}
    cache = PseudoLabelCache(root / "pseudolabels")
    assert cache.manifest()["dataset"] == "rig"
    datamodule, train_set = _train_set(root)
    sample, index = train_set[0], train_set.index
    filenames = [cam.filename for info in index.keyframes for cam in info.cameras]
    assert len(filenames) == 2 * N_CAMS
    assert sorted(cache.keys("vfm")) == sorted(filenames)  # keyed by CameraInfo.filename

    # a distorted camera's entry is the tiny ViT's features of the *undistorted* image: the
    # same provider on that image saved losslessly as a pinhole file, and not on the recorded one
    records = prep_dataset.PrepTarget("rig", root, [(datamodule, ("train",))]).images().images
    models = {index.lens(r.camera).model for r in records}
    assert models == {"opencv", "fisheye"}, models
    record = next(r for r in records if r.is_distorted and r.lens and r.lens.model == "fisheye")
    recorded = read_rgb(root / record.rel)
    undistorted = index.lens(record.camera).undistort(recorded)
    assert np.abs(undistorted.astype(float) - recorded.astype(float)).mean() > 5
    pinhole_root = tmp_path / "pinhole"
    (pinhole_root / record.rel).parent.mkdir(parents=True)
    cv2.imwrite(str(pinhole_root / record.rel) + ".png", undistorted[..., ::-1])
    pinhole = ImageRecord(record.keyframe, replace(record.camera, filename=record.rel + ".png"))
    basis = PcaBasis.load(root / "pseudolabels" / "vfm" / "pca.npz")
    model = load_dinov3(MODEL, rig["weights"], TINY)
    expected = basis.project(Dinov3FeatureProvider(model, pinhole_root, (32, 64)).features(pinhole))
    stored = cache.read_vfm(record.rel)
    np.testing.assert_allclose(stored, expected, atol=2e-2, rtol=1e-2)
    raw = ImageRecord(record.keyframe, record.camera)  # no lens: the recorded image as is
    of_recorded = basis.project(Dinov3FeatureProvider(model, root, (32, 64)).features(raw))
    assert np.abs(of_recorded - stored).max() > 10 * 2e-2

    # the sample's VFM targets come from these entries
    assert_vfm_targets_from_cache(
        sample, cache, index.keyframes[0].cameras, lambda: _train_set(root)[1][0]
    )


def test_explicit_lidar_depth_matches_the_rendered_pinhole_depth(
    rig: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root, out = rig["root"], tmp_path / "cache"
    argv = ["depth", "--provider", "lidar", "--dataset-kind", "rig", "--dataroot", str(root)]
    argv += ["--out", str(out), "--no-progress"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["entries"] == {"depth": 2 * N_CAMS}
    cache = PseudoLabelCache(out)
    assert cache.manifest()["dataset"] == "rig"
    scene, cameras = load_scene(CONFIG, 0), {c.channel: c for c in CONFIG.rig().cameras}
    within = []
    for key in cache.keys("depth"):
        # logs/<scene>/cameras/<channel>/<t_ns>.jpg: the renderer's pinhole depth at the
        # recorded K, i.e. the depth of the undistorted image
        _, log_id, _, channel, name = Path(key).parts
        assert log_id == scene.name
        t_us = int(Path(name).stem) // 1000
        exact = scene.render_camera(cameras[channel], t_us, with_rgb=False).depth_m
        depth = cache.read_depth(key)
        assert depth.shape == exact.shape == (CONFIG.image_height, CONFIG.image_width)
        hit = (depth > 0) & (exact > 0)
        assert hit.sum() > 300  # a 160 px image holds a few hundred lidar returns or more
        error = np.abs(depth[hit] - exact[hit])
        assert np.median(error) < 0.1, key
        within.append(error < 0.05 * depth[hit] + 0.05)
    # the lidar hits the surface the camera sees but for occlusion by the lidar-camera baseline,
    # which differs by camera (measured 0.63 of the returns within 5 % on one front-left image,
    # 0.90-1.0 on the others)
    assert np.mean(np.concatenate(within)) > 0.9
    # a rerun redoes nothing; --split names a stage of splits.json
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 2 * N_CAMS
    assert main([*argv, "--split", "val"]) == 2
    assert "rig val stage" in capsys.readouterr().err
    assert main([*argv, "--split", "mini"]) == 2
    assert "a rig-log split is one of ['train', 'val', 'test']" in capsys.readouterr().err


def test_grounded_sam_refuses_a_distorted_camera(rig: dict[str, Path]) -> None:
    """GroundingDINO decodes files itself: a distorted camera is refused, the cameras named."""
    datamodule, _ = _train_set(rig["root"])
    records = prep_dataset.PrepTarget("rig", rig["root"], [(datamodule, ("train",))])
    images = records.images().images
    with pytest.raises(PrepError, match=r"--provider grounded_sam2 .*CAM_BACK \(fisheye\)"):
        refuse_distorted(images, "grounded_sam2")
    pinhole = [ImageRecord(r.keyframe, r.camera) for r in images]
    refuse_distorted(pinhole, "grounded_sam")  # no lens: nothing to refuse
