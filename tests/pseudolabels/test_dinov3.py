from __future__ import annotations

import json

import numpy as np
import pytest
import timm
import torch

from queryocc_pl.cli.prep import main
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels.dinov3 import PcaBasis, fit_pca, load_dinov3, pca_subset
from queryocc_pl.pseudolabels.images import PrepError

from .conftest import SAMPLE_ROOT, VERSION

MODEL = "vit_base_patch16_dinov3"
TINY = {"embed_dim": 32, "depth": 1, "num_heads": 2}


def _make_tiny_weights(path) -> None:
    torch.manual_seed(0)
    model = timm.create_model(MODEL, pretrained=False, num_classes=0, **TINY)
    torch.save(model.state_dict(), path)


def test_pca_matches_the_covariance_eigenvectors() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 6)) * np.array([5.0, 3.0, 2.0, 1.0, 0.5, 0.1]) + 7.0
    basis = fit_pca(x, 3, {"k": 1})
    eigval, eigvec = np.linalg.eigh(np.cov(x, rowvar=False))
    order = np.argsort(eigval)[::-1][:3]
    np.testing.assert_allclose(basis.explained_variance, eigval[order], rtol=1e-9)
    np.testing.assert_allclose(np.abs(basis.components @ eigvec[:, order]), np.eye(3), atol=1e-9)
    np.testing.assert_allclose(basis.project(x).var(axis=0, ddof=1), eigval[order], rtol=1e-9)
    signs = basis.components[np.arange(3), np.abs(basis.components).argmax(axis=1)]
    assert np.all(signs > 0)
    assert pca_subset(10, 3) == [0, 4, 9]
    assert pca_subset(2, 5) == [0, 1]
    with pytest.raises(PrepError, match="dim"):
        fit_pca(x, 7)


def test_weights_errors(tmp_path) -> None:
    with pytest.raises(PrepError, match="weights file not found"):
        load_dinov3(MODEL, tmp_path / "missing.pth")
    with pytest.raises(PrepError, match="not in the local Hugging Face cache"):
        load_dinov3("vit_small_patch16_dinov3.lvd1689m", None, {**TINY})
    with pytest.raises(PrepError, match="unknown timm model"):
        load_dinov3("dinov9_vit_x")


def test_cli_vfm_end_to_end_with_a_tiny_local_vit(tmp_path, capsys) -> None:
    weights = tmp_path / "tiny.pth"
    _make_tiny_weights(weights)
    out = tmp_path / "cache"
    argv = ["vfm", "--provider", "dinov3", "--dataroot", str(SAMPLE_ROOT), "--version", VERSION]
    argv += [
        "--out",
        str(out),
        "--weights",
        str(weights),
        "--model",
        MODEL,
        "--model-kwargs",
        json.dumps(TINY),
    ]
    argv += [
        "--dim",
        "4",
        "--pca-samples",
        "3",
        "--patches-per-image",
        "10",
        "--input-size",
        "64",
        "112",
    ]
    argv += ["--limit", "3", "--no-progress", "--device", "cpu"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["processed"], summary["entries"]) == (3, {"vfm": 3})
    cache = PseudoLabelCache(out)
    key = "samples/CAM_FRONT/n015-2018-07-24-11-22-45+0800__CAM_FRONT__1532402927612460.jpg"
    stored = np.load(cache.path("vfm", key))
    assert stored.dtype == np.float16
    assert stored.shape == (4, 7, 4)
    basis = PcaBasis.load(out / "vfm" / "pca.npz")
    assert basis.components.shape == (4, 32)
    assert basis.mean.shape == (32,)
    assert basis.meta["dim"] == 4
    assert basis.meta["model"] == MODEL
    entry = cache.manifest()["products"]["vfm"]
    assert entry["parameters"]["pca_file"] == "vfm/pca.npz"
    assert len(entry["parameters"]["pca_sha256"]) == 64
    # The stored features are the PCA projection of the model's patch tokens.
    from queryocc_pl.pseudolabels.dinov3 import Dinov3FeatureProvider
    from queryocc_pl.pseudolabels.images import select_images

    model = load_dinov3(MODEL, weights, TINY)
    record = select_images(SAMPLE_ROOT, VERSION, limit=1).images[0]
    feats = Dinov3FeatureProvider(model, SAMPLE_ROOT, (64, 112)).features(record)
    np.testing.assert_allclose(
        stored.astype(np.float32), basis.project(feats), atol=2e-2, rtol=1e-2
    )
    before = {p: p.read_bytes() for p in sorted((out / "vfm").rglob("*.np*"))}
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 3
    assert {p: p.read_bytes() for p in sorted((out / "vfm").rglob("*.np*"))} == before
    other_dim = [("3" if argv[i - 1] == "--dim" else a) for i, a in enumerate(argv)]
    assert main(other_dim) == 2
    assert "pca.npz was fitted with" in capsys.readouterr().err


@pytest.mark.slow
def test_vfm_shards_run_concurrently_and_equal_one_unsharded_run(tmp_path) -> None:
    """Two concurrent `queryocc-prep vfm --shard K/2`: one fits the PCA (the same subset as an
    unsharded run), both write their features; the cache equals the unsharded one byte for byte."""
    import os
    import subprocess
    import sys

    weights = tmp_path / "tiny.pth"
    _make_tiny_weights(weights)
    base = ["vfm", "--provider", "dinov3", "--dataroot", str(SAMPLE_ROOT), "--version", VERSION]
    base += ["--weights", str(weights), "--model", MODEL, "--model-kwargs", json.dumps(TINY)]
    base += ["--dim", "4", "--pca-samples", "3", "--patches-per-image", "10"]
    base += ["--input-size", "64", "112", "--limit", "5", "--no-progress", "--device", "cpu"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1", "WANDB_MODE": "offline"}
    prep = [sys.executable, "-m", "queryocc_pl.cli.prep", *base]
    whole = subprocess.run([*prep, "--out", str(tmp_path / "whole")], env=env, timeout=300)
    assert whole.returncode == 0  # same threads as the shards: the same floats
    command = [*prep, "--out", str(tmp_path / "shards")]
    shards = [
        subprocess.Popen([*command, "--shard", f"{k}/2"], env=env, stdout=subprocess.PIPE)
        for k in range(2)
    ]
    outputs = [p.communicate(timeout=300)[0] for p in shards]
    assert [p.returncode for p in shards] == [0, 0]
    processed = [json.loads(o)["processed"] for o in outputs]
    assert sorted(processed) == [2, 3]  # 5 images: every other one per shard

    def tree(root):
        return {
            str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
        }

    assert tree(tmp_path / "shards") == tree(tmp_path / "whole")
