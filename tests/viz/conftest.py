"""Make the browser helpers of ``tests/viz/chromium.py`` importable here, and gate the tests that
drive the browser on Debian's ``chromium`` being installed."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from chromium import chromium_path


@pytest.fixture(scope="session")
def needs_chromium(request: pytest.FixtureRequest) -> str:
    """The system Chromium. Missing, the test is skipped with one summary line, unless the run
    requires the browser (``--require-browser``: ``make test-all``, ``.ci/run``), where it fails."""
    try:
        return chromium_path()
    except FileNotFoundError as error:
        if request.config.getoption("--require-browser"):
            pytest.fail(f"{error} (--require-browser)", pytrace=False)
        pytest.skip(
            "the viewer's browser tests did not run: Debian's chromium is not installed "
            "(apt-get install chromium; make test-all requires it)"
        )
