"""The tests import this checkout's generated LCM types (build/lcmgen/python, `make types`) ahead of
whichever checkout the venv's .pth file names, so that a worktree tests its own lcmtypes/*.lcm; the
stacks the tests start inherit the same path through PYTHONPATH."""

import os
import sys
from pathlib import Path

_GEN = Path(__file__).resolve().parent / "build" / "lcmgen" / "python"
if (_GEN / "atlas_lcm").is_dir():
    if str(_GEN) not in sys.path:
        sys.path.insert(0, str(_GEN))
    _pp = os.environ.get("PYTHONPATH", "")
    if str(_GEN) not in _pp.split(os.pathsep):
        os.environ["PYTHONPATH"] = os.pathsep.join([str(_GEN)] + ([_pp] if _pp else []))
