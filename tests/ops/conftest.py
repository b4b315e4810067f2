"""Make ``ops_synthetic`` importable (also by the DDP worker processes, through PYTHONPATH)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
