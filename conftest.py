"""The tests import this checkout's generated LCM types (build/lcmgen/python, `make types`) ahead of
whichever checkout the venv's .pth file names, so that a worktree tests its own lcmtypes/*.lcm."""

import sys
from pathlib import Path

_GEN = Path(__file__).resolve().parent / "build" / "lcmgen" / "python"
if (_GEN / "atlas_lcm").is_dir() and str(_GEN) not in sys.path:
    sys.path.insert(0, str(_GEN))
