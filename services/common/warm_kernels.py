"""Compile every numba kernel of the 1 kHz and DDP paths once, into their __pycache__ folders.

    python -m services.common.warm_kernels

`make` runs it before the targets that start services, so that a fresh checkout's first run does
not spend its start-up (tens of seconds on a cold cache) compiling inside each service.
"""

from __future__ import annotations

import time


def main() -> int:
    from services.controller import kernels as controller_kernels
    from services.estimator import fast as estimator_kernels
    from services.planner import kernels as planner_kernels

    for name, mod in (("controller", controller_kernels), ("estimator", estimator_kernels),
                      ("planner", planner_kernels)):  # fmt: skip
        t0 = time.monotonic()
        mod.warm_up()
        print(f"numba kernels: {name} ready in {time.monotonic() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
