import json
import os

import numpy as np
import pytest

from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.pseudolabels import PseudoLabelCache, PseudoLabelMissingError

REL = "samples/CAM_FRONT/n015__CAM_FRONT__1.jpg"


@pytest.mark.parametrize("layout", ["shuffled", "raster"])
def test_round_trip_of_all_products(tmp_path, layout) -> None:
    cache = PseudoLabelCache(
        tmp_path, dataset="simtown", layout=None if layout == "shuffled" else layout
    )
    assert cache.layout == layout  # shuffled: the default of a new cache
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
    suffix = {"shuffled": (".shuffled.npy", ".shuffled.npy"), "raster": (".npy", ".png")}[layout]
    assert (tmp_path / "depth" / (REL + suffix[0])).is_file()
    assert (tmp_path / "semantics" / (REL + suffix[1])).is_file()
    assert not list(tmp_path.rglob("*.tmp"))
    cache.record("depth", provider="test", parameters={}, count=1)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert (manifest["version"], manifest["layout"]) == (2, layout)
    assert PseudoLabelCache(tmp_path).layout == layout  # read back from the manifest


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


def test_an_unknown_layout_is_refused_by_argument_and_by_manifest(tmp_path) -> None:
    with pytest.raises(QueryOccInputError, match=r"cache layout must be one of .*, got 'tiled'"):
        PseudoLabelCache(tmp_path, layout="tiled")
    cache = PseudoLabelCache(tmp_path)
    with pytest.raises(QueryOccInputError, match=r"cache layout must be one of .*, got 'tiled'"):
        cache.set_layout("tiled")
    manifest = {"format": "queryocc-pseudolabels", "version": 2, "layout": "tiled"}
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(QueryOccInputError, match=r"manifest.json: layout must be one of"):
        _ = PseudoLabelCache(tmp_path).layout


def test_version_1_manifest_reads_as_raster(tmp_path) -> None:
    manifest = {"format": "queryocc-pseudolabels", "version": 1, "dataset": None, "products": {}}
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    cache = PseudoLabelCache(tmp_path)
    assert cache.layout == "raster"
    assert cache.path("depth", REL).name.endswith(".jpg.npy")
    assert cache.path("semantics", REL).name.endswith(".jpg.png")


def test_windows_of_both_layouts_are_equal(tmp_path) -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(0, 90, (37, 53)).astype(np.float16)
    labels = rng.integers(0, 15, (37, 53)).astype(np.uint8)
    layouts = {}
    for layout in ("shuffled", "raster"):
        cache = PseudoLabelCache(tmp_path / layout, layout=layout)
        cache.write_depth(REL, depth)
        cache.write_semantics(REL, labels)
        layouts[layout] = (cache.open_depth(REL, (37, 53)), cache.open_semantics(REL, (37, 53)))
    for start, count in ((0, 37 * 53), (1900, 500), (5, 1)):  # 1900 + 500 wraps around
        for a, b in zip(layouts["shuffled"], layouts["raster"], strict=True):
            index_a, values_a = a.take(start, count)
            index_b, values_b = b.take(start, count)
            np.testing.assert_array_equal(index_a, index_b)
            np.testing.assert_array_equal(values_a, values_b)
    whole, _ = layouts["shuffled"][0].take(0, 37 * 53)
    assert sorted(whole.tolist()) == list(range(37 * 53))  # a window of everything: every pixel
    np.testing.assert_array_equal(layouts["shuffled"][0].full(), depth)


def test_shuffled_entries_that_are_truncated_or_foreign_name_the_file(tmp_path) -> None:
    cache = PseudoLabelCache(tmp_path)
    cache.write_depth(REL, np.ones((20, 30), dtype=np.float32))
    path = cache.path("depth", REL)
    path.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(ValueError, match=r"CAM_FRONT.*: corrupt depth entry: .*truncated"):
        cache.open_depth(REL)
    with pytest.raises(ValueError, match="truncated"):
        cache.read_depth(REL)
    cache.write_depth(REL, np.ones((20, 30), dtype=np.float32))
    with pytest.raises(ValueError, match="expected the image size"):
        cache.open_depth(REL, (30, 20))  # transposed
    labels = np.zeros((20, 30), dtype=np.uint8)
    labels[3, 4] = 77
    path = cache.path("semantics", REL)
    from queryocc_pl.formats.pixel_maps import shuffled_bytes

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(shuffled_bytes(labels))  # bypasses write_semantics' checks
    with pytest.raises(ValueError, match=r"CAM_FRONT.*class id\(s\) \[77\]"):
        cache.open_semantics(REL).take(0, 600)
    with pytest.raises(ValueError, match=r"\[77\]"):
        cache.read_semantics(REL)


@pytest.mark.parametrize("layout", ["shuffled", "raster"])
def test_missing_and_corrupt_entries_name_the_file(tmp_path, layout) -> None:
    cache = PseudoLabelCache(tmp_path, layout=layout)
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
