"""No run of six or more lines repeats (same shape) inside ``src/queryocc_pl/data``: the base
datamodule and dataset own what the adapters share. Checked with the workplace's ``duplicates``
tool where it is installed (it is on the CI machine)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / "src" / "queryocc_pl" / "data"


@pytest.mark.skipif(
    shutil.which("duplicates") is None, reason="the duplicates tool is not installed"
)
def test_the_data_stage_repeats_no_six_line_run() -> None:
    result = subprocess.run(
        ["duplicates", "--seconds", "60"], cwd=DATA, capture_output=True, text=True, timeout=120
    )
    first = result.stdout.strip().splitlines()[0] if result.stdout.strip() else result.stderr
    assert first.startswith("no duplicates"), result.stdout
