"""No run of six or more lines repeats between the modules of ``src/queryocc_pl/data``: the base
datamodule and dataset own what the adapters share. Checked with pylint's duplicate-code checker
(symilar; pylint is a dev dependency, pyproject.toml): blank lines, comments, docstrings, imports
and function signatures are left out of the comparison (pylint's defaults). ``slow`` (symilar
compares every pair of lines in pure Python: ~10 s of CPU), so it runs in ``make test-all``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / "src" / "queryocc_pl" / "data"
#: the shortest run that counts as a repeat; pylint reports runs *longer* than
#: --min-similarity-lines (symilar's ``eff_cmn_nb > min_similarity_lines``), hence RUN - 1
RUN = 6


@pytest.mark.slow
def test_the_data_stage_repeats_no_six_line_run() -> None:
    command = [sys.executable, "-m", "pylint", "--disable=all", "--enable=duplicate-code"]
    command += [f"--min-similarity-lines={RUN - 1}", "--score=n", str(DATA)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    # pylint exits 0 with no message; R0801 (duplicate-code) lists each repeated run and its files
    assert result.returncode == 0, result.stdout + result.stderr
