"""Stand-in processes for the runner's fault tests.

    python -m tests.faults.fake_services sim SECONDS --lcm-url URL   SIM_STATUS with a sim clock at 10x
    python -m tests.faults.fake_services refuse                      says why on stderr, exits 2
"""

import sys
import time

if sys.argv[1] == "refuse":
    print("[planner] ERROR footsteps refused: footstep 0: too long", file=sys.stderr)
    raise SystemExit(2)

from services.common import lcm_util  # noqa: E402

url = sys.argv[sys.argv.index("--lcm-url") + 1]
lc = lcm_util.make_lcm(url)
t_end = time.monotonic() + float(sys.argv[2])
utime = 0
while time.monotonic() < t_end:
    lc.publish(lcm_util.SIM_STATUS, lcm_util.status_msg("sim", utime, 0, "", 0.0, {}).encode())
    utime += 100_000  # 0.1 s of sim time every 0.01 s of wall time
    time.sleep(0.01)
