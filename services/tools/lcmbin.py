"""Paths of the real LCM programs shipped in the lcm wheel (lcm-logger, lcm-logplayer, lcm-spy).

Use these, not the console scripts in .venv/bin: those are Python wrappers that run the program
with subprocess.call, which on SIGINT SIGKILLs it -- lcm-logger then dies without flushing and
the log ends mid-event (measured: every run's tail lost). The programs here handle the signal.
"""

from __future__ import annotations

import shutil
from pathlib import Path


def lcm_program(name: str) -> str:
    """Absolute path of LCM program `name` (the wheel's own binary/script, else one on PATH)."""
    import lcm

    p = (Path(lcm.LCM_BIN_DIR) / name).resolve()
    if p.exists():
        return str(p)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"{name} not found in {p.parent} nor on PATH")
    return found
