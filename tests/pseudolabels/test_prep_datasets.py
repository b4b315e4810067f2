"""``queryocc-prep`` on Argoverse 2 and nuPlan: simtown written in both layouts, labelled from a
training config and explicitly, and read back by the AV2 / nuPlan datamodules."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from vfm_cache_checks import assert_vfm_targets_from_cache

from queryocc_pl.cli import prep_dataset
from queryocc_pl.cli.prep import main
from queryocc_pl.data.av2_datamodule import AV2DataModule
from queryocc_pl.data.nuplan_datamodule import NuPlanDataModule
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels.dinov3 import Dinov3FeatureProvider, PcaBasis, load_dinov3
from queryocc_pl.pseudolabels.images import PrepError
from queryocc_pl.supervision.config import SupervisionConfig
from simtown.config import SimConfig
from simtown.generate import write_world

from .test_dinov3 import MODEL, TINY, _make_tiny_weights

CONFIG = SimConfig(
    scenes=1, frames=2, seed=5, image_width=160, image_height=90, val_scenes=0,
    lidar_azimuth_steps=256,
)  # fmt: skip
#: one sweep per keyframe period was exported, so every sweep is a keyframe at these rates
KEYFRAME_HZ = {"av2": 10.0, "nuplan": 20.0}
CLASSES = {"av2": AV2DataModule, "nuplan": NuPlanDataModule}
N_CAMS = {"av2": 7, "nuplan": 8}
VFM_ARGS = ["--model", MODEL, "--model-kwargs", json.dumps(TINY), "--dim", "4"]
VFM_ARGS += ["--pca-samples", "4", "--patches-per-image", "10", "--input-size", "32", "64"]
VFM_ARGS += ["--no-progress", "--device", "cpu"]


@pytest.fixture(scope="module")
def worlds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One simtown drive (2 keyframes) as AV2 and as nuPlan; the renderer's exact depth is
    moved to ``<root>/rendered`` (a reference for the lidar depth), leaving no cache at the
    datamodules' default ``<root>/pseudolabels``."""
    base = tmp_path_factory.mktemp("prep-worlds")
    roots = {}
    for kind in ("av2", "nuplan"):
        root = base / kind
        write_world(CONFIG, root, kind, sweeps_per_keyframe=1, pseudolabels=True, progress=False)
        shutil.move(root / "pseudolabels", root / "rendered")
        roots[kind] = root
    weights = base / "tiny-dinov3.pth"
    _make_tiny_weights(weights)
    roots["weights"] = weights
    return roots


def _data_block(kind: str, root: Path) -> dict[str, Any]:
    return {
        "class_path": f"{CLASSES[kind].__module__}.{CLASSES[kind].__name__}",
        "init_args": {
            "root": str(root),
            "keyframe_hz": KEYFRAME_HZ[kind],
            "image_size": [64, 128],
            "num_workers": 0,
            "pin_memory": False,
            "supervision": {
                "source": "lidar",
                "use_vfm": True,
                "use_semantics": False,
                "offsets": [0],
                "points_per_frame": 1500,
                "n_queries": 1024,
                "depth_stride": 8,
            },
        },
    }


def _config(tmp_path: Path, kind: str, root: Path) -> Path:
    path = tmp_path / f"{kind}.yaml"
    path.write_text(yaml.safe_dump({"seed_everything": 0, "data": _data_block(kind, root)}))
    return path


def _train_set(kind: str, root: Path) -> Any:
    init = _data_block(kind, root)["init_args"]
    sup = init["supervision"]
    init["supervision"] = SupervisionConfig(**{**sup, "offsets": tuple(sup["offsets"])})
    init["image_size"] = tuple(init["image_size"])
    datamodule = CLASSES[kind](**init)
    train_set = datamodule.build_dataset("train")  # what setup("fit") builds (no val split here)
    return datamodule, train_set


@pytest.mark.parametrize("kind", ["av2", "nuplan"])
def test_vfm_from_a_config_is_what_the_datamodule_reads(
    kind: str, worlds: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = worlds[kind]
    config = _config(tmp_path, kind, root)
    argv = ["vfm", "--config", str(config), "--weights", str(worlds["weights"]), *VFM_ARGS]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    # 2 keyframes x the rig's cameras, into the cache the datamodule opens by default
    assert summary["entries"] == {"vfm": 2 * N_CAMS[kind]}
    cache = PseudoLabelCache(root / "pseudolabels")
    assert cache.manifest()["dataset"] == kind
    datamodule, train_set = _train_set(kind, root)
    sample, index = train_set[0], train_set.index
    filenames = [cam.filename for info in index.keyframes for cam in info.cameras]
    assert sorted(cache.keys("vfm")) == sorted(filenames)  # keyed by CameraInfo.filename
    # every map is its image uniformly downscaled (AV2's portrait camera included)
    for info in index.keyframes:
        for cam in info.cameras:
            assert cache.read_vfm(cam.filename, (cam.height_px, cam.width_px)).shape[2] == 4
    # the stored features are the PCA projection of the tiny ViT's patch tokens
    basis = PcaBasis.load(root / "pseudolabels" / "vfm" / "pca.npz")
    record = prep_dataset.PrepTarget(kind, root, [(datamodule, ("train",))]).images(1).images[0]
    model = load_dinov3(MODEL, worlds["weights"], TINY)
    provider = Dinov3FeatureProvider(model, train_set.root, (32, 64))
    np.testing.assert_allclose(
        cache.read_vfm(record.rel), basis.project(provider.features(record)), atol=2e-2, rtol=1e-2
    )

    # the sample's VFM targets come from these entries
    assert_vfm_targets_from_cache(
        sample, cache, index.keyframes[0].cameras, lambda: _train_set(kind, root)[1][0]
    )


@pytest.mark.parametrize("kind", ["av2", "nuplan"])
def test_explicit_lidar_depth_matches_the_rendered_depth(
    kind: str, worlds: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root, out = worlds[kind], tmp_path / "cache"
    argv = ["depth", "--provider", "lidar", "--dataset-kind", kind, "--dataroot", str(root)]
    argv += ["--keyframe-hz", str(KEYFRAME_HZ[kind]), "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["entries"] == {"depth": 2 * N_CAMS[kind]}
    cache, rendered = PseudoLabelCache(out), PseudoLabelCache(root / "rendered")
    assert cache.manifest()["dataset"] == kind
    for key in cache.keys("depth"):
        depth, exact = cache.read_depth(key), rendered.read_depth(key)
        assert depth.shape == exact.shape
        hit = depth > 0
        assert hit.sum() > 300  # a 160 px image holds a few hundred lidar returns or more
        # the lidar hits the surface the camera sees: occlusion by the 1-2 m baseline aside,
        # the projected depth is the renderer's (pose at the image time, extrinsics, intrinsics)
        error = np.abs(depth[hit] - exact[hit])
        assert np.median(error) < 0.1, key
        assert np.mean(error < 0.05 * depth[hit] + 0.05) > 0.9, key
    # a rerun redoes nothing; another dataset kind into this cache is refused, folder named
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 2 * N_CAMS[kind]
    other = "nuplan" if kind == "av2" else "av2"
    wrong = ["depth", "--provider", "lidar", "--dataset-kind", other]
    wrong += ["--dataroot", str(worlds[other]), "--out", str(out), "--no-progress"]
    assert main(wrong) == 2
    err = capsys.readouterr().err
    assert str(out) in err
    assert f"for dataset {kind!r}, not {other!r}" in err
    # sweeps and lidarseg need the nuScenes devkit
    assert main([*argv, "--sweeps", "1"]) == 2
    assert "--sweeps is nuScenes-only" in capsys.readouterr().err
    sem = ["semantics", "--provider", "lidarseg", *argv[3:]]
    assert main(sem) == 2
    assert (
        "--provider lidarseg (nuScenes-lidarseg labels) is nuScenes-only" in capsys.readouterr().err
    )


def test_a_mixture_needs_a_dataset_choice(worlds: dict[str, Path], tmp_path: Path) -> None:
    mixed = {
        "class_path": "queryocc_pl.data.mixed_datamodule.MixedDataModule",
        "init_args": {
            "datasets": [
                _data_block("av2", worlds["av2"]),
                _data_block("nuplan", worlds["nuplan"]),
            ],
            "num_workers": 0,
        },
    }
    for child, name in zip(mixed["init_args"]["datasets"], ("sim-av2", "sim-nuplan"), strict=True):
        child["init_args"]["dataset_name"] = name
    config = tmp_path / "mixed.yaml"
    config.write_text(yaml.safe_dump({"data": mixed}))
    overlay = tmp_path / "overlay.yaml"  # a later file overlays the block, as for `fit`
    overlay.write_text(yaml.safe_dump({"data": {"init_args": {"batch_size": 3}}}))
    parser = __import__("queryocc_pl.cli.prep", fromlist=["build_parser"]).build_parser()

    def resolve(*extra: str) -> prep_dataset.PrepTarget | None:
        argv = ["vfm", "--config", str(config), "--config", str(overlay), *extra]
        return prep_dataset.resolve_target(parser.parse_args(argv))

    with pytest.raises(
        PrepError, match=r"--dataset NAME_OR_INDEX \(0: sim-av2 \(AV2DataModule\), 1: sim-nuplan"
    ):
        resolve()
    with pytest.raises(PrepError, match="'7': no such dataset"):
        resolve("--dataset", "7")
    by_name, by_index = resolve("--dataset", "sim-nuplan"), resolve("--dataset", "0")
    assert by_name is not None
    assert by_index is not None
    assert (by_name.kind, by_name.out) == ("nuplan", worlds["nuplan"] / "pseudolabels")
    assert (by_index.kind, by_index.parts[0][1]) == ("av2", ("train", "val", "test"))
    only_train = resolve("--dataset", "0", "--stage", "train", "train")
    assert only_train is not None
    assert only_train.parts[0][1] == ("train",)
    with pytest.raises(PrepError, match="either --config"):
        resolve("--dataroot", str(worlds["av2"]))
