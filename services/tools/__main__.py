"""python -m services.tools {replay|replay-check|analyze|spy} ..."""
import sys

from services.tools import analyze, replay, replay_check, spy

_TOOLS = {"replay": replay.main, "replay-check": replay_check.main, "analyze": analyze.main, "spy": spy.main}

if len(sys.argv) < 2 or sys.argv[1] not in _TOOLS:
    print(__doc__, file=sys.stderr)
    raise SystemExit(2)
raise SystemExit(_TOOLS[sys.argv[1]](sys.argv[2:]))
