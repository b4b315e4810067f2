"""queryocc-prep convert: a raster (version-1) cache rewritten in the shuffled layout, resumably,
giving the same training samples."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from queryocc_pl.cli.prep import main as prep_main
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels import convert as convert_module
from queryocc_pl.pseudolabels.convert import convert_cache
from queryocc_pl.pseudolabels.images import PrepError
from queryocc_pl.supervision.config import SupervisionConfig


def _as_raster(world: Path) -> Path:
    """Rewrite ``world``'s shuffled cache as the version-1 raster cache an older release wrote."""
    source = PseudoLabelCache(world / "pseudolabels")
    assert source.layout == "shuffled"
    target = PseudoLabelCache(world / "pseudolabels-raster", layout="raster")
    for rel in source.keys("depth"):
        target.write_depth(rel, source.read_depth(rel))
    for rel in source.keys("semantics"):
        target.write_semantics(rel, source.read_semantics(rel))
    manifest = json.loads(source.manifest_path.read_text())
    manifest["version"] = 1
    del manifest["layout"]
    target.manifest_path.write_text(json.dumps(manifest))
    shutil.rmtree(world / "pseudolabels")
    (world / "pseudolabels-raster").rename(world / "pseudolabels")
    return world / "pseudolabels"


def _train_set(root: Path):
    dm = NuScenesDataModule(
        dataroot=str(root),
        version="v1.0-simtown",
        image_size=(32, 64),
        supervision=SupervisionConfig(offsets=(-1, 0, 1), points_per_frame=700, n_queries=4096),
        pseudolabel_root=str(root / "pseudolabels"),
        occ3d_root=None,
        batch_size=1,
        num_workers=0,
    )
    dm.setup("fit")
    return dm.train_set


def test_convert_cli_rewrites_a_raster_cache_and_training_samples_stay_identical(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    world = tmp_path / "world"
    shutil.copytree(simtown_root, world)
    cache_root = _as_raster(world)
    raster_cache = PseudoLabelCache(cache_root)
    assert raster_cache.layout == "raster"
    depth_keys = raster_cache.keys("depth")
    before = {rel: raster_cache.read_depth(rel) for rel in depth_keys}
    samples = [_train_set(world)[(i, 1)] for i in range(2)]

    # queryocc-prep convert in-process (its main; the console script's process:
    # tests/cli/test_exit_status.py)
    assert prep_main(["convert", "--cache", str(cache_root), "--no-progress"]) == 0
    printed = capsys.readouterr()
    summary = json.loads(printed.out)
    assert summary["converted"] == 2 * len(depth_keys)
    assert summary["entries"] == {"depth": len(depth_keys), "semantics": len(depth_keys)}
    converted = PseudoLabelCache(cache_root)
    assert converted.layout == "shuffled"
    assert not list(cache_root.rglob("*.png"))  # raster files removed
    assert converted.keys("depth", layout="raster") == []
    for rel, depth in before.items():
        np.testing.assert_array_equal(converted.read_depth(rel), depth)
    for i, old in enumerate(samples):
        new = _train_set(world)[(i, 1)]
        for name in ("queries", "occ", "sem", "depth", "images"):
            assert torch.equal(getattr(old, name), getattr(new, name)), name


def test_convert_resumes_after_a_failure_and_finishes_an_interrupted_clean_up(
    simtown_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    world = tmp_path / "world"
    shutil.copytree(simtown_root, world)
    cache_root = _as_raster(world)
    n_entries = 2 * len(PseudoLabelCache(cache_root).keys("depth"))
    real = convert_module._convert_entry
    calls = []

    def dies_at_the_fifth(root: str, product: str, rel: str) -> bool:
        calls.append(rel)
        if len(calls) == 5:
            raise OSError("No space left on device")
        return real(root, product, rel)

    monkeypatch.setattr(convert_module, "_convert_entry", dies_at_the_fifth)
    with pytest.raises(PrepError, match="No space left on device"):
        convert_cache(cache_root, progress=False)
    monkeypatch.undo()
    assert PseudoLabelCache(cache_root).layout == "raster"  # still readable as before
    assert len(list(cache_root.rglob("*.shuffled.npy"))) == 4
    result = convert_cache(cache_root, progress=False, keep_raster=True)
    assert (result["converted"], result["skipped"]) == (n_entries - 4, 4)
    assert PseudoLabelCache(cache_root).layout == "shuffled"
    assert len(list(cache_root.rglob("*.png"))) == n_entries // 2  # kept
    # a rerun (e.g. after a kill during the clean-up) removes what is left
    result = convert_cache(cache_root, progress=False)
    assert (result["converted"], result["raster_removed"]) == (0, n_entries)
    assert not list(cache_root.rglob("*.png"))


def test_convert_refuses_a_folder_without_a_manifest(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert prep_main(["convert", "--cache", str(tmp_path)]) == 2
    assert f"{tmp_path / 'manifest.json'}: no pseudo-label manifest" in capsys.readouterr().err
