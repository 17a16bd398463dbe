"""A stand-in process for the runner's tests: `python -m tests.scenario.fake_proc SECONDS [term]`
sleeps, then exits 0 (or, with `term`, as if it had been sent SIGTERM); other arguments ignored."""

import os
import signal
import sys
import time

time.sleep(float(sys.argv[1]))
if len(sys.argv) > 2 and sys.argv[2] == "term":
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)
