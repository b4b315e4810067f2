import json
import os

import numpy as np
import pytest

from queryocc_pl.pseudolabels import PseudoLabelCache, PseudoLabelMissingError

REL = "samples/CAM_FRONT/n015__CAM_FRONT__1.jpg"


def test_round_trip_of_all_products(tmp_path) -> None:
    cache = PseudoLabelCache(tmp_path, dataset="simtown")
    depth = np.array([[1.5, 0.0], [np.nan, 80.25]], dtype=np.float32)
    cache.write_depth(REL, depth)
    back = cache.read_depth(REL)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, np.array([[1.5, 0.0], [0.0, 80.25]], dtype=np.float32))
    labels = np.array([[0, 14], [255, 3]], dtype=np.uint8)
    cache.write_semantics(REL, labels)
    np.testing.assert_array_equal(cache.read_semantics(REL), labels)
    feats = np.arange(24, dtype=np.float32).reshape(2, 3, 4) / 7
    cache.write_vfm(REL, feats)
    np.testing.assert_allclose(cache.read_vfm(REL), feats, atol=1e-3)
    assert (tmp_path / "depth" / (REL + ".npy")).is_file()
    assert (tmp_path / "semantics" / (REL + ".png")).is_file()
    assert not list(tmp_path.rglob("*.tmp"))


def test_manifest_records_products_and_checks_dataset(tmp_path) -> None:
    cache = PseudoLabelCache(tmp_path, dataset="simtown")
    cache.record("depth", provider="renderer", parameters={"noise": 0.0}, count=12)
    cache.record("semantics", provider="renderer", parameters={}, count=12)
    assert cache.products() == {"depth", "semantics"}
    data = json.loads((tmp_path / "manifest.json").read_text())
    assert data["products"]["depth"]["count"] == 12
    with pytest.raises(ValueError, match="dataset 'simtown'"):
        PseudoLabelCache(tmp_path, dataset="av2").manifest()
    (tmp_path / "manifest.json").write_text("{broken")
    with pytest.raises(ValueError, match="not valid JSON"):
        cache.manifest()


def test_missing_and_corrupt_entries_name_the_file(tmp_path) -> None:
    cache = PseudoLabelCache(tmp_path)
    with pytest.raises(PseudoLabelMissingError, match="CAM_FRONT"):
        cache.read_depth(REL)
    path = cache.path("depth", REL)
    os.makedirs(path.parent)
    path.write_bytes(b"not a npy file")
    with pytest.raises(ValueError, match="corrupt depth"):
        cache.read_depth(REL)
    with pytest.raises(ValueError, match="relative image path"):
        cache.path("depth", "../escape.jpg")
    with pytest.raises(ValueError, match="uint8"):
        cache.write_semantics(REL, np.zeros((2, 2), dtype=np.int32))
