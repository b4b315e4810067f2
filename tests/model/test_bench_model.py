"""`queryocc-bench model` on CPU with tiny settings."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from queryocc_pl.bench import model as bench_model
from queryocc_pl.cli.bench import main

TINY = str(Path(__file__).resolve().parents[2] / "configs" / "model" / "tiny.yaml")
PAPER = str(Path(__file__).resolve().parents[2] / "configs" / "model" / "queryocc.yaml")


def _make_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_model.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_bench_reports_stage_timings_on_cpu() -> None:
    args = _make_args(
        "--config", TINY, "--queries", "500", "--image-size", "32", "64", "--cameras", "2",
        "--repeats", "1", "--warmup", "0",
    )  # fmt: skip
    result = bench_model.run(args)
    for key in ("encoder_ms", "lcs_ms", "bev_ms", "decode_ms", "total_ms", "fps"):
        assert result[key] > 0.0
    parts = sum(result[k] for k in ("encoder_ms", "lcs_ms", "bev_ms", "decode_ms"))
    assert parts == pytest.approx(result["total_ms"], rel=0.05)
    assert result["peak_mem_kind"] == "process_max_rss"
    assert result["peak_mem_mb"] > 10
    assert result["device"] == "cpu"
    assert result["params_m"] == pytest.approx(2.45, abs=0.01)
    assert result["config"]["lcs"]["grid_size"] == 96
    json.dumps(result)


def test_bench_train_step_and_cli(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["model", "--config", TINY, "--queries", "200", "--image-size", "32", "64",
            "--cameras", "1", "--repeats", "1", "--warmup", "0", "--train-step", "--bf16"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["mode"] == "train_step"
    assert result["bf16"] is True
    assert result["backward_ms"] > 0.0


def test_range_sweep_contraction_keeps_memory_constant() -> None:
    result = bench_model.run(_make_args("--config", PAPER, "--range-sweep"))
    sweep = result["range_sweep"]
    assert sweep["cell_size_m"] == pytest.approx(0.16)
    # 1 x 160 x 625 x 625 fp32 = 238.4 MiB at both ranges.
    assert sweep["contraction"]["40m"]["bev_mb"] == sweep["contraction"]["200m"]["bev_mb"]
    assert sweep["contraction"]["40m"]["bev_mb"] == pytest.approx(238.42, abs=0.01)
    assert sweep["no_contraction"]["40m"]["grid_size"] == 500
    assert sweep["no_contraction"]["200m"]["grid_size"] == 2500
    ratio = sweep["no_contraction"]["200m"]["bev_mb"] / sweep["no_contraction"]["40m"]["bev_mb"]
    assert ratio == pytest.approx(25.0)
