from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from queryocc_pl.cli.prep import main
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels import metric3d as m3d
from queryocc_pl.pseudolabels.images import PrepError, select_images

from .conftest import SAMPLE_ROOT, VERSION

#: A stand-in for Metric3D's hubconf: same entry-point name and ``inference`` contract; the
#: "model" predicts a canonical depth of 20 m everywhere except 999 in the mean-padded band.
FAKE_HUBCONF = """
import torch

dependencies = ["torch"]


class _Fake(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.scale = torch.nn.Parameter(torch.ones(1))

    def inference(self, data):
        x = data["input"]
        padded = (x.abs().sum(dim=1, keepdim=True) == 0)
        depth = torch.where(padded, torch.full_like(x[:, :1], 999.0), 20.0 * self.scale)
        return depth, torch.ones_like(depth), {}


def metric3d_vit_small(pretrain=False, **kwargs):
    assert pretrain is False
    return _Fake()
"""


def _make_repo(root: Path) -> tuple[Path, Path]:
    repo = root / "Metric3D"
    repo.mkdir()
    (repo / "hubconf.py").write_text(FAKE_HUBCONF)
    weights = root / "metric_depth_vit_small_800k.pth"
    torch.save({"model_state_dict": {"scale": torch.ones(1)}}, weights)
    return repo, weights


def test_letterbox_of_a_nuscenes_image() -> None:
    box = m3d.letterbox((900, 1600), (616, 1064))
    assert box.scale == pytest.approx(0.665)
    assert box.resized_hw == (598, 1064)
    assert box.pad == (9, 9, 0, 0)
    assert box.input_hw == (616, 1064)
    assert m3d.letterbox((100, 100), (616, 1064)).pad == (0, 0, 224, 224)


def test_preprocess_pads_with_the_mean_and_normalises() -> None:
    image = np.zeros((90, 160, 3), dtype=np.uint8)
    image[..., 0] = 255
    box = m3d.letterbox((90, 160), (616, 1064))
    x = m3d.preprocess(image, box)
    assert x.shape == (1, 3, 616, 1064)
    top = box.pad[0]
    assert torch.all(x[0, :, :top] == 0)  # padding is the mean -> 0 after normalising
    assert x[0, 0, 300, 500].item() == pytest.approx((255 - 123.675) / 58.395, rel=1e-5)
    assert x[0, 1, 300, 500].item() == pytest.approx(-116.28 / 57.12, rel=1e-5)


def test_postprocess_rescales_canonical_depth_and_crops_the_padding() -> None:
    box = m3d.letterbox((900, 1600), (616, 1064))
    canonical = torch.full((616, 1064), 999.0)
    canonical[9 : 616 - 9] = 20.0
    depth = m3d.postprocess(canonical, box, fx_px=1266.4, out_hw=(225, 400))
    assert depth.shape == (225, 400)
    assert depth.dtype == np.float32
    np.testing.assert_allclose(depth, 20.0 * 1266.4 * 0.665 / 1000.0, rtol=1e-6)
    far = m3d.postprocess(torch.full((616, 1064), 1e6), box, 1266.4, (9, 16))
    assert far.max() == m3d.MAX_DEPTH_M
    with pytest.raises(ValueError, match="expected"):
        m3d.postprocess(torch.zeros(10, 10), box, 1.0, (9, 16))


def test_missing_weights_repo_and_package_are_clear_errors(tmp_path, monkeypatch) -> None:
    repo, weights = _make_repo(tmp_path)
    with pytest.raises(PrepError, match=r"weights file not found.*JUGGHM/Metric3D.*--weights"):
        m3d.load_metric3d("metric3d_vit_large", tmp_path / "nope.pth", repo)
    with pytest.raises(PrepError, match=r"git clone https://github.com/YvanYin/Metric3D.*--repo"):
        m3d.load_metric3d("metric3d_vit_small", weights, tmp_path / "no-clone")
    with pytest.raises(PrepError, match="unknown Metric3D model"):
        m3d.load_metric3d("metric3d_vit_huge", weights, repo)
    monkeypatch.setattr(m3d, "has_package", lambda name: False)
    with pytest.raises(PrepError, match="pip install mmengine"):
        m3d.load_metric3d("metric3d_vit_small", weights, repo)


def test_cli_metric3d_with_a_local_hub_repo(tmp_path, monkeypatch, capsys) -> None:
    repo, weights = _make_repo(tmp_path)
    argv = ["depth", "--provider", "metric3d", "--dataroot", str(SAMPLE_ROOT), "--version", VERSION]
    argv += ["--out", str(tmp_path / "cache"), "--model", "metric3d_vit_small", "--scale", "0.1"]
    argv += ["--limit", "2", "--no-progress", "--device", "cpu"]
    assert main([*argv, "--repo", str(repo)]) == 2  # no --weights
    assert "--weights FILE" in capsys.readouterr().err
    monkeypatch.setattr(m3d, "has_package", lambda name: True)  # the fake repo needs no mmengine
    assert main([*argv, "--repo", str(repo), "--weights", str(weights)]) == 0
    assert json.loads(capsys.readouterr().out)["processed"] == 2
    cache = PseudoLabelCache(tmp_path / "cache")
    assert cache.manifest()["products"]["depth"]["parameters"]["model"] == "metric3d_vit_small"
    for record in select_images(SAMPLE_ROOT, VERSION, limit=2).images:
        depth = cache.read_depth(record.rel)
        assert depth.shape == (90, 160)
        expected = 20.0 * record.camera.intrinsics[0, 0] * 0.665 / 1000.0
        np.testing.assert_allclose(depth, expected, rtol=2e-3)  # float16 storage
