from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from queryocc_pl.cli.prep import main
from queryocc_pl.pseudolabels import PseudoLabelCache
from queryocc_pl.pseudolabels.frequencies import cache_frequencies, count_labels
from queryocc_pl.pseudolabels.images import PrepError
from queryocc_pl.supervision import log_frequency_weights


def _make_cache(root) -> PseudoLabelCache:
    cache = PseudoLabelCache(root)
    a = np.full((4, 5), 10, dtype=np.uint8)  # 20 driveable_surface
    a[0, :] = 255  # 5 of them unknown -> 15 driveable
    b = np.zeros((2, 5), dtype=np.uint8)  # 10 barrier
    b[1, :] = 3  # 5 car, 5 barrier
    cache.write_semantics("samples/CAM_FRONT/a.jpg", a)
    cache.write_semantics("samples/CAM_BACK/b.jpg", b)
    return cache


def test_counts_percent_and_weights(tmp_path) -> None:
    _make_cache(tmp_path)
    result = cache_frequencies(tmp_path, "lidar")
    assert (result["images"], result["labelled_pixels"], result["unknown_pixels"]) == (2, 25, 5)
    assert result["counts"]["driveable_surface"] == 15
    assert result["counts"]["car"] == 5
    assert result["percent"]["driveable_surface"] == 60.0
    assert result["percent"]["barrier"] == 20.0
    counts = [result["counts"][n] for n in result["counts"]]
    expected = log_frequency_weights([float(c) for c in counts])
    got = torch.tensor(list(result["weights"].values()))
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=0)
    assert (
        result["weights"]["bicycle"]
        > result["weights"]["car"]
        > result["weights"]["driveable_surface"]
    )
    assert result["reference_percent"]["driveable_surface"] == 37.93


def test_cli_writes_json_and_rejects_bad_caches(tmp_path, capsys) -> None:
    _make_cache(tmp_path / "c")
    out = tmp_path / "freq.json"
    assert main(["frequencies", "--cache", str(tmp_path / "c"), "--json-out", str(out)]) == 0
    assert json.loads(out.read_text())["percent"]["car"] == 20.0
    assert json.loads(capsys.readouterr().out)["reference_source"] == "pseudo"
    assert main(["frequencies", "--cache", str(tmp_path / "empty")]) == 2
    assert "no semantics entries" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"\[20\]"):
        count_labels(np.array([[1, 20]], dtype=np.uint8))
    PseudoLabelCache(tmp_path / "bad").write_semantics(
        "x.jpg", np.full((2, 2), 255, dtype=np.uint8)
    )
    with pytest.raises(PrepError, match="every semantics pixel is unknown"):
        cache_frequencies(tmp_path / "bad")
