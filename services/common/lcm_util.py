"""LCM plumbing shared by all nodes: URLs, message <-> numpy conversion, validation counters.

Every node reads its URL from --lcm-url, else $LCM_DEFAULT_URL, else DEFAULT_URL. Multicast uses
ttl=0 so no packet leaves the machine, unless $ATLAS_LCM_LAN=1 opts in to a larger ttl (services on
two hosts, README).
"""

from __future__ import annotations

import logging
import os
import random
import re
import time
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
WALK_VELOCITY_COMMAND = "WALK_VELOCITY_COMMAND"  # walk_velocity_command_t: teleoperation
SIM_TERRAIN = "SIM_TERRAIN"  # service_status_t: the sim's terrain as JSON, once a second of sim time
ESTIMATOR_STATUS = "ESTIMATOR_STATUS"
PLANNER_STATUS = "PLANNER_STATUS"
TIMING_REPORT = "TIMING_REPORT"
# the scenario runner's record of every command line it started (services/scenario/run_config.py)
RUN_CONFIG = "RUN_CONFIG"

log = logging.getLogger("lcm_util")


LAN_ENV = "ATLAS_LCM_LAN"  # "1": multicast with ttl > 0 is allowed (packets leave the host)
_lan_logged: set = set()


def lan_allowed() -> bool:
    return os.environ.get(LAN_ENV) == "1"


def resolve_url(url: str | None = None) -> str:
    """The LCM URL to use; refuse multicast URLs whose ttl is not 0 unless $ATLAS_LCM_LAN=1."""
    url = url or os.environ.get("LCM_DEFAULT_URL") or DEFAULT_URL
    if url.startswith("udpm://"):
        m = re.search(r"[?&]ttl=(\d+)", url)
        if m is None:
            url += ("&" if "?" in url else "?") + "ttl=0"
        elif m.group(1) != "0":
            if not lan_allowed():
                raise ValueError(f"LCM URL {url!r}: ttl must be 0 (packets must not leave the machine; "
                                 f"set {LAN_ENV}=1 to run services on several hosts)")
            if url not in _lan_logged:
                _lan_logged.add(url)
                log.warning("LCM URL %s: ttl %s, packets leave this host (%s=1)", url, m.group(1), LAN_ENV)
        if "recv_buf_size=" not in url:
            url += f"&recv_buf_size={RECV_BUF_BYTES}"
    return url


def make_lcm(url: str | None = None):
    """An lcm.LCM on the URL; in a fault run ($ATLAS_LINK_FAULTS set) wrapped by services.common.lossy."""
    import lcm

    url = resolve_url(url)
    lc = lcm.LCM(url)
    if os.environ.get("ATLAS_LINK_FAULTS"):
        from services.common import lossy

        lc = lossy.wrap_from_env(lc, url)
    return lc


def unique_test_url(seed: int | None = None, ttl: int = 0) -> str:
    """A multicast URL on a fresh port (ttl=0 unless asked), so concurrent runs never cross-talk."""
    rng = random.Random(seed if seed is not None else (os.getpid() * 7919) ^ random.getrandbits(32))
    port = rng.randrange(20000, 60000)
    return f"udpm://239.255.76.67:{port}?ttl={ttl}&recv_buf_size={RECV_BUF_BYTES}"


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


def spin(lc, timeout_ms=100, on_idle=None, max_interrupts: int = 10, drain: bool = False,
         busy_poll_s: float = 0.0) -> None:
    """Handle messages until SIGTERM or Ctrl-C: the main loop of a service node.

    A signal interrupting the wait makes lcm's handle_timeout raise OSError (EINTR); that is not an
    error, the SIGTERM flag ends the loop. More than `max_interrupts` failures in a row are re-raised.
    on_idle() runs after every wait (e.g. a bounded-wait check). With `drain`, every message already
    queued is handled before on_idle() runs, so a node that keeps only its newest input (and answers
    it in on_idle) skips what went stale in the queue. timeout_ms: [ms], or a function returning it
    (read before every wait). busy_poll_s > 0: after each wake-up, poll for the next message for up
    to this long before blocking, so that the CPU does not go idle between two 1 kHz inputs (on a
    virtual machine a halted virtual CPU can take milliseconds to wake up for the next datagram)."""
    import select
    import signal

    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    failures = 0
    fd = lc.fileno()
    try:
        while running[0]:
            try:
                wait = timeout_ms() if callable(timeout_ms) else timeout_ms
                if busy_poll_s > 0.0:
                    t_poll_end = time.perf_counter() + busy_poll_s
                    while not select.select([fd], [], [], 0.0)[0] and time.perf_counter() < t_poll_end:
                        pass
                if lc.handle_timeout(wait) > 0 and drain:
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


# ---- Kernel-side channel filter: a process receives only the packets of its own channels.
# udpm delivers every packet of the group to every process joined to it; on this kind of virtual
# machine each unwanted packet still costs the receiver a wake-up and a recv (tens of us), six
# times a tick. A classic BPF program on LCM's receive socket drops them in the kernel instead.
_SO_ATTACH_FILTER = 26  # linux/asm-generic/socket.h
_UDP_HEADER = 8  # a UDP socket's filter sees the datagram from its UDP header on
_LCM_SHORT_MAGIC = int.from_bytes(b"LC02", "big")  # unfragmented message: magic, seqno, channel\0, data


def channel_filter_program(channels) -> list[tuple[int, int, int, int]]:
    """Classic BPF (code, jt, jf, k) accepting an LCM datagram whose channel is one of `channels`,
    and every datagram that is not an unfragmented LCM message (fragments carry the channel only in
    their first part, so they all pass); everything else is dropped."""
    ld = {4: 0x20, 2: 0x28, 1: 0x30}  # BPF_LD | BPF_{W,H,B} | BPF_ABS
    jeq, ret = 0x15, 0x06  # BPF_JMP | BPF_JEQ | BPF_K, BPF_RET | BPF_K
    blocks = []
    for ch in channels:
        name = ch.encode() + b"\0"
        tests, i = [], 0
        while i < len(name):
            n = 4 if len(name) - i >= 4 else (2 if len(name) - i >= 2 else 1)
            tests.append((n, _UDP_HEADER + 8 + i, int.from_bytes(name[i : i + n], "big")))
            i += n
        blocks.append(tests)
    starts, pos = [], 2
    for tests in blocks:
        starts.append(pos)
        pos += 2 * len(tests) + 1
    drop, accept_other = pos, pos + 1
    prog = [(ld[4], 0, 0, _UDP_HEADER), (jeq, 0, accept_other - 2, _LCM_SHORT_MAGIC)]
    for b, tests in enumerate(blocks):
        nxt = starts[b + 1] if b + 1 < len(blocks) else drop
        for n, off, k in tests:
            prog.append((ld[n], 0, 0, off))
            jf = nxt - len(prog) - 1
            if jf > 255:
                raise ValueError("channel filter too long for BPF jump offsets")
            prog.append((jeq, 0, jf, k))
        prog.append((ret, 0, 0, 0xFFFFFFFF))
    prog += [(ret, 0, 0, 0), (ret, 0, 0, 0xFFFFFFFF)]
    return prog


def _udp_sockets_on_port(port: int) -> list[int]:
    """File descriptors of this process's UDP sockets bound to `port` (Linux /proc)."""
    inodes = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if int(f[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f[9])
    fds = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:[") and target[8:-1] in inodes:
            fds.append(int(fd))
    return fds


def receive_only(lc, url: str | None, channels, log_: logging.Logger | None = None) -> bool:
    """Attach the channel filter to the receive socket of `lc` (call after its subscriptions). Only
    for udpm URLs, on Linux, with exactly one LCM receive socket on the port in this process
    (otherwise another LCM instance would lose its channels; lcm_rx's own sockets do not count);
    ATLAS_LCM_FILTER=0 turns it off. Returns whether the filter is in place; says why not in the log."""
    import socket

    log_ = log_ or log
    url = resolve_url(url)
    m = re.match(r"udpm://[^:/?]+:(\d+)", url)
    if os.environ.get("ATLAS_LCM_FILTER", "1") == "0":
        log_.info("channel filter off (ATLAS_LCM_FILTER=0)")
        return False
    if m is None:
        log_.info("channel filter off (%s is not a udpm URL)", url)
        return False
    from services.common.lcm_rx import OPEN_FDS

    fds = [fd for fd in _udp_sockets_on_port(int(m.group(1))) if fd not in OPEN_FDS]
    if len(fds) != 1:
        log_.warning("channel filter not attached: %d receive sockets on the port", len(fds))
        return False
    sock = socket.socket(fileno=fds[0])
    try:
        attach_channel_filter(sock, channels)
    except OSError as e:
        log_.warning("channel filter not attached: %s", e)
        return False
    finally:
        sock.detach()
    log_.info("receiving only %s (kernel channel filter)", ", ".join(sorted(channels)))
    return True


def attach_channel_filter(sock, channels) -> None:
    """Attach channel_filter_program(channels) to a socket object (raises OSError if refused)."""
    import ctypes
    import socket
    import struct

    prog = channel_filter_program(channels)
    arr = (ctypes.c_uint64 * len(prog))()
    for i, (code, jt, jf, k) in enumerate(prog):
        arr[i] = struct.unpack("=Q", struct.pack("=HBBI", code, jt, jf, k))[0]
    # struct sock_fprog {unsigned short len; struct sock_filter *filter;}, native layout
    fprog = struct.pack("HP", len(prog), ctypes.addressof(arr))
    sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, fprog)
    _FILTERS.append(arr)  # the kernel copies the program; kept anyway for the process's life


_FILTERS: list = []
