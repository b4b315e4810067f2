import sys
from pathlib import Path

# the helpers shared by the rig-log test files (rig_log_compare.py)
sys.path.insert(0, str(Path(__file__).parent))
