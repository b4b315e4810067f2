"""Make the browser helpers of ``tests/viz/chromium.py`` importable here."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
