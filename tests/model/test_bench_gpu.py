"""``queryocc-bench gpu`` (``make bench-gpu``): one JSON with every section, here on the CPU at
tiny sizes; without CUDA and without ``--device cpu`` it refuses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from queryocc_pl.cli.bench import main

REPO = Path(__file__).resolve().parents[2]


def test_every_section_reports_on_the_cpu(
    simtown_root: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["gpu", "--device", "cpu", "--model-config", str(REPO / "configs/model/tiny.yaml")]
    argv += ["--queries", "2000", "--image-size", "96", "256", "--repeats", "1", "--no-bf16"]
    argv += ["--rayiou-samples", "1", "--world", str(simtown_root)]
    argv += ["--data-config", str(REPO / "configs/demo.yaml"), "--data-samples", "1"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["device"] == "cpu"
    for section in ("forward", "train_step", "rayiou", "data"):
        assert "error" not in report[section], report[section].get("traceback")
    assert report["forward"]["mode"] == "inference"
    assert report["forward"]["fps"] > 0
    assert {"encoder_ms", "lcs_ms", "bev_ms", "decode_ms"} <= set(report["forward"])
    assert report["train_step"]["mode"] == "train_step"
    assert report["train_step"]["backward_ms"] > 0
    assert report["train_step"]["peak_mem_mb"] > 0
    assert report["rayiou"]["ms_per_sample"] > 0
    assert report["data"]["s_per_sample"] > 0


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_refuses_without_cuda(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["gpu"]) == 2
    assert "no CUDA device" in capsys.readouterr().err
