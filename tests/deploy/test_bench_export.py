"""``queryocc-bench export``: no GPU figure is invented, and a wrong folder is named."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import torch

from queryocc_pl.bench.export import TENSORRT_COMMANDS, _gpu_section, run
from queryocc_pl.errors import InputFileMissingError


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_gpu_section_reports_absence_without_a_figure() -> None:
    section = _gpu_section()
    assert section["available"] is False
    assert "torch.cuda.is_available() is False" in section["reason"]
    assert not any(key.endswith("_ms") for key in section)
    assert all(command.startswith("trtexec ") for command in TENSORRT_COMMANDS)


def test_a_folder_without_an_export_is_named(tmp_path: Path) -> None:
    args = argparse.Namespace(model=str(tmp_path), ckpt=None, repeats=1, threads=1)
    with pytest.raises(InputFileMissingError, match="not an export folder"):
        run(args)
