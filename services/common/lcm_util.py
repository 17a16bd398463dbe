"""LCM plumbing shared by all nodes: URLs, message <-> numpy conversion, validation counters.

Every node reads its URL from --lcm-url, else $LCM_DEFAULT_URL, else DEFAULT_URL. Multicast
always uses ttl=0 so no packet leaves the machine.
"""

from __future__ import annotations

import logging
import os
import random
import re
from collections import Counter

import numpy as np

from services.common.state import NQ, NV, RobotState, StateError

# recv_buf_size: 4 MB socket buffers (the kernel's rmem_max here): with the default 208 kB a
# process descheduled for ~0.1 s on 2 busy cores dropped 0.3-1 % of the 1 kHz state messages.
RECV_BUF_BYTES = 4 * 1024 * 1024
DEFAULT_URL = f"udpm://239.255.76.67:7667?ttl=0&recv_buf_size={RECV_BUF_BYTES}"

# Channel names (docs/CONTRACTS.md).
SENSORS = "ATLAS_SENSORS"
GROUND_TRUTH = "ATLAS_GROUND_TRUTH"
STATE = "ATLAS_STATE"
COMMAND = "ATLAS_COMMAND"
FOOTSTEP_PLAN = "FOOTSTEP_PLAN"
WALKING_PLAN = "WALKING_PLAN"
CONTROLLER_STATUS = "CONTROLLER_STATUS"
SIM_STATUS = "SIM_STATUS"
ESTIMATOR_STATUS = "ESTIMATOR_STATUS"
PLANNER_STATUS = "PLANNER_STATUS"
TIMING_REPORT = "TIMING_REPORT"

log = logging.getLogger("lcm_util")


def resolve_url(url: str | None = None) -> str:
    """The LCM URL to use; refuse multicast URLs whose ttl is not 0."""
    url = url or os.environ.get("LCM_DEFAULT_URL") or DEFAULT_URL
    if url.startswith("udpm://"):
        m = re.search(r"[?&]ttl=(\d+)", url)
        if m is None:
            url += ("&" if "?" in url else "?") + "ttl=0"
        elif m.group(1) != "0":
            raise ValueError(f"LCM URL {url!r}: ttl must be 0 (packets must not leave the machine)")
        if "recv_buf_size=" not in url:
            url += f"&recv_buf_size={RECV_BUF_BYTES}"
    return url


def make_lcm(url: str | None = None):
    import lcm

    return lcm.LCM(resolve_url(url))


def unique_test_url(seed: int | None = None) -> str:
    """A multicast URL on a fresh port (ttl=0), so concurrent runs never cross-talk."""
    rng = random.Random(seed if seed is not None else (os.getpid() * 7919) ^ random.getrandbits(32))
    port = rng.randrange(20000, 60000)
    return f"udpm://239.255.76.67:{port}?ttl=0&recv_buf_size={RECV_BUF_BYTES}"


class RejectCounter:
    """Counts rejected messages by reason and logs the first few of each kind with context."""

    def __init__(self, name: str, log_first: int = 5):
        self.name = name
        self.counts: Counter[str] = Counter()
        self.log_first = log_first
        self.last_message = ""

    def reject(self, reason: str, detail: str) -> None:
        self.counts[reason] += 1
        self.last_message = f"{reason}: {detail}"
        if self.counts[reason] <= self.log_first:
            log.warning("%s rejected message (%s): %s", self.name, reason, detail)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def state_from_msg(msg) -> RobotState:
    """robot_state_t -> RobotState, validated (raises StateError)."""
    if msg.nq != NQ or msg.nv != NV or len(msg.q) != NQ or len(msg.v) != NV:
        raise StateError(f"state tick {msg.tick}: nq={msg.nq} nv={msg.nv}, expected {NQ} {NV}")
    st = RobotState(
        utime=int(msg.utime),
        tick=int(msg.tick),
        q=np.asarray(msg.q, dtype=float),
        v=np.asarray(msg.v, dtype=float),
        contact=np.asarray(msg.contact, dtype=bool),
        force_z=np.asarray(msg.force_z_foot, dtype=float),
        source=msg.source,
    )
    return st.validate()


def state_to_msg(st: RobotState):
    from atlas_lcm import robot_state_t

    msg = robot_state_t()
    msg.utime = int(st.utime)
    msg.tick = int(st.tick)
    msg.nq = NQ
    msg.nv = NV
    msg.q = st.q.tolist()
    msg.v = st.v.tolist()
    msg.contact = [bool(c) for c in st.contact]
    msg.force_z_foot = [float(f) for f in st.force_z]
    msg.source = st.source
    return msg


def joint_command_msg(utime: int, tick: int, tau, kp, kd, q_desired, v_desired, source: str):
    """joint_command_t answering sensor tick `tick` (arrays in JOINT_NAMES order)."""
    from atlas_lcm import joint_command_t

    msg = joint_command_t()
    msg.utime = int(utime)
    msg.sensor_tick = int(tick)
    msg.num_joints = len(tau)
    msg.tau_commanded = np.asarray(tau, dtype=float).tolist()
    msg.kp = np.asarray(kp, dtype=float).tolist()
    msg.kd = np.asarray(kd, dtype=float).tolist()
    msg.q_desired = np.asarray(q_desired, dtype=float).tolist()
    msg.v_desired = np.asarray(v_desired, dtype=float).tolist()
    msg.source = source
    return msg


def status_msg(service: str, utime: int, status: int, message: str, compute_us: float, counters: dict):
    from atlas_lcm import service_status_t

    msg = service_status_t()
    msg.utime = int(utime)
    msg.service = service
    msg.status = int(status)
    msg.message = message
    msg.compute_us = float(compute_us)
    msg.num_counters = len(counters)
    msg.counter_name = list(counters.keys())
    msg.counter_value = [int(v) for v in counters.values()]
    return msg


def setup_logging(name: str, level: str = "INFO") -> logging.Logger:
    logging.basicConfig(level=level, format=f"[{name}] %(levelname)s %(message)s")
    return logging.getLogger(name)


def spin(lc, timeout_ms: int = 100, on_idle=None, max_interrupts: int = 10, drain: bool = False) -> None:
    """Handle messages until SIGTERM or Ctrl-C: the main loop of a service node.

    A signal interrupting the wait makes lcm's handle_timeout raise OSError (EINTR); that is not an
    error, the SIGTERM flag ends the loop. More than `max_interrupts` failures in a row are re-raised.
    on_idle() runs after every wait (e.g. a bounded-wait check). With `drain`, every message already
    queued is handled before on_idle() runs, so a node that keeps only its newest input (and answers
    it in on_idle) skips what went stale in the queue."""
    import select
    import signal

    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    failures = 0
    fd = lc.fileno()
    try:
        while running[0]:
            try:
                if lc.handle_timeout(timeout_ms) > 0 and drain:
                    while select.select([fd], [], [], 0.0)[0]:
                        lc.handle()
                failures = 0
            except OSError:
                failures += 1
                if failures > max_interrupts:
                    raise
                continue
            if on_idle is not None:
                on_idle()
    except KeyboardInterrupt:
        pass


def realtime_process_setup(log_: logging.Logger) -> None:
    """For the 1 kHz loops: move everything allocated at start-up out of the garbage collector's
    reach (gc.freeze), so a full collection walks only what the loop allocates (milliseconds less)."""
    import gc

    gc.collect()
    gc.freeze()
    sched = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    log_.info("scheduling: %s priority %d, nice %d, cpus %s", names.get(sched, sched),
              os.sched_getparam(0).sched_priority, os.nice(0), sorted(os.sched_getaffinity(0)))
