"""Start the services of a scenario as separate OS processes on a private LCM URL, log every
channel with lcm-logger, wait for the simulator to finish, stop the rest.

Each run gets its own folder (runs/<time>_<name>/) with lcm.log, one <service>.log per process
(its stderr/stdout) and the JSON report.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.common import lcm_util
from services.tools.lcmbin import lcm_program

REPO = Path(__file__).resolve().parents[2]


@dataclass
class ProcSpec:
    name: str
    argv: list[str]  # after "python -m"
    is_sim: bool = False


# CPU placement and priority per process (issue 14): the simulator and the estimator on CPU 0 (the
# estimator runs while the sim waits for its next deadline), the controller alone on CPU 1, all
# three at a raised CFS priority (nice -10) so the planner, the monitor and the logger take the rest.
# Not SCHED_FIFO: a real-time process that cannot keep up never sleeps, and then starves the
# kernel's softirq thread that delivers the loopback packets (measured: the sim received no command
# at all). The processes off the 1 kHz chain run as SCHED_BATCH: a batch task that wakes (a logged
# message, a plan request) does not preempt the running one, it waits for the scheduler tick, so
# the chain is not interrupted at every message it publishes.
# Keys: name -> (cpu or None, SCHED_FIFO priority or 0, nice, SCHED_BATCH).
SCHED_PLAN = {
    "sim": (0, 0, -10, False),
    "controller": (1, 0, -10, False),
    "stand_pd": (1, 0, -10, False),
    "estimator": (0, 0, -10, False),
    "lcm-logger": (None, 0, -5, True),
    "planner": (None, 0, -5, True),
    "monitor": (None, 0, 5, True),
    "viewer": (None, 0, 10, True),  # a browser view: last in line for the CPUs
}


def apply_sched(name: str, pid: int, enabled: bool = True, pin: bool = True) -> str:
    """Place process `pid` as SCHED_PLAN says (its CPU only with `pin`); returns the log line (what
    was set, or why not)."""
    if not enabled or name not in SCHED_PLAN:
        return f"sched: {name} left as started"
    cpu, prio, nice, batch = SCHED_PLAN[name]
    cpu = cpu if pin else None
    done, failed = [], []
    ncpu = len(os.sched_getaffinity(0))
    if cpu is not None and ncpu >= 2:
        try:
            os.sched_setaffinity(pid, {cpu % ncpu})
            done.append(f"cpu {cpu % ncpu}")
        except OSError as e:
            failed.append(f"cpu {cpu}: {e.strerror}")
    if prio > 0:
        try:
            os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(prio))
            done.append(f"SCHED_FIFO {prio}")
        except OSError as e:
            failed.append(f"SCHED_FIFO {prio}: {e.strerror} (needs root or CAP_SYS_NICE)")
    elif batch:
        try:
            os.sched_setscheduler(pid, os.SCHED_BATCH, os.sched_param(0))
            done.append("SCHED_BATCH")
        except OSError as e:
            failed.append(f"SCHED_BATCH: {e.strerror}")
    if nice:
        try:
            os.setpriority(os.PRIO_PROCESS, pid, nice)
            done.append(f"nice {nice}")
        except OSError as e:
            failed.append(f"nice {nice}: {e.strerror}")
    line = f"sched: {name} " + (", ".join(done) or "unchanged")
    return line + (f"; NOT set: {'; '.join(failed)}" if failed else "")


@dataclass
class RunResult:
    run_dir: Path
    lcm_log: Path
    returncodes: dict[str, int | None] = field(default_factory=dict)
    wall_time_s: float = 0.0
    sim_exit_ok: bool = False
    cpu_s: dict[str, float] = field(default_factory=dict)  # CPU time (user + system) per process [s]
    # CPU seconds per wall second of each process over the second half of the run (start-up excluded)
    cpu_share_late: dict[str, float] = field(default_factory=dict)
    # services that ended before the sim did (killed, or exited by themselves): name -> (exit code,
    # wall seconds into the run); the runner stops the others only after the sim has finished
    exited_early: dict[str, tuple[int, float]] = field(default_factory=dict)


def new_run_dir(name: str, base: Path | None = None) -> Path:
    base = base or REPO / "runs"
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base.mkdir(parents=True, exist_ok=True)
    i = 0
    while True:  # mkdir itself is the test, so two runs started in the same second get two folders
        d = base / (f"{stamp}_{name}" if i == 0 else f"{stamp}_{name}_{i}")
        try:
            d.mkdir()
            return d
        except FileExistsError:
            i += 1


class Progress(threading.Thread):
    """Prints sim time and real-time factor from SIM_STATUS while the run goes on."""

    def __init__(self, url: str, duration_s: float, enabled: bool = True):
        super().__init__(daemon=True)
        self.url, self.duration_s, self.enabled = url, duration_s, enabled
        self.stop = threading.Event()
        self.last_t = 0.0

    def run(self):
        from atlas_lcm import service_status_t

        lc = lcm_util.make_lcm(self.url)
        t_wall0 = time.monotonic()
        printed = [-1.0]

        def on_status(_c, data):
            try:
                msg = service_status_t.decode(data)
            except ValueError:
                return
            self.last_t = msg.utime * 1e-6
            if self.enabled and self.last_t - printed[0] >= 1.0:
                printed[0] = self.last_t
                wall = time.monotonic() - t_wall0
                print(
                    f"  sim {self.last_t:6.2f} / {self.duration_s:.1f} s   wall {wall:6.1f} s   "
                    f"rtf {self.last_t / max(wall, 1e-9):.2f}",
                    file=sys.stderr,
                    flush=True,
                )

        lc.subscribe(lcm_util.SIM_STATUS, on_status)
        while not self.stop.is_set():
            lc.handle_timeout(100)


def run_stack(
    procs: list[ProcSpec],
    run_dir: Path,
    url: str,
    duration_s: float,
    timeout_s: float,
    on_started=None,
    progress: bool = True,
    sched: bool = True,
    pin: bool = True,
) -> RunResult:
    """Run the processes; `on_started(url)` is called once all are launched (e.g. to publish a
    FOOTSTEP_PLAN). Returns when the sim process exits (or timeout_s of wall time passes).
    sched: place the processes per SCHED_PLAN (lines in <run_dir>/sched.log and on stderr); pin: with
    their CPUs (real time, where sim and chain run in parallel; in lockstep one process runs at a time
    and waking a process on the other, idle virtual CPU only adds latency)."""
    lcm_log = run_dir / "lcm.log"
    env = dict(os.environ, LCM_DEFAULT_URL=url, PYTHONUNBUFFERED="1")
    logger = subprocess.Popen(
        [lcm_program("lcm-logger"), "-q", "-f", f"--lcm-url={url}", "--flush-interval=200", str(lcm_log)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(run_dir / "lcm-logger.log", "w"),
    )
    sched_lines = [apply_sched("lcm-logger", logger.pid, sched, pin)]
    prog = Progress(url, duration_s, enabled=progress)
    prog.start()
    time.sleep(0.3)  # logger subscribed before anything is published
    running: dict[str, subprocess.Popen] = {}
    t0 = time.monotonic()
    result = RunResult(run_dir=run_dir, lcm_log=lcm_log)
    sim_name = None
    try:
        for spec in sorted(procs, key=lambda s: s.is_sim):  # services first, the sim last
            out = open(run_dir / f"{spec.name}.log", "w")
            running[spec.name] = subprocess.Popen(
                [sys.executable, "-m", *spec.argv, "--lcm-url", url],
                env=env,
                cwd=REPO,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
            sched_lines.append(apply_sched(spec.name, running[spec.name].pid, sched, pin))
            if spec.is_sim:
                sim_name = spec.name
        (run_dir / "sched.log").write_text("\n".join(sched_lines) + "\n")
        if progress or any("NOT set" in line for line in sched_lines):
            for line in sched_lines:
                print(f"  {line}", file=sys.stderr)
        if on_started is not None:
            on_started(url)
        assert sim_name is not None, "a scenario needs a sim process"
        sim = running[sim_name]
        pids = dict({n: p.pid for n, p in running.items()}, **{"lcm-logger": logger.pid})
        samples: dict[str, list] = {n: [] for n in pids}
        while sim.poll() is None:
            now = time.monotonic()
            for name, pid in pids.items():  # last reading before the process ends (0.1 s resolution)
                t_cpu = _cpu_seconds(pid)
                if t_cpu is not None:
                    result.cpu_s[name] = t_cpu
                    samples[name].append((now, t_cpu))
            if time.monotonic() - t0 > timeout_s:
                print(f"scenario: wall-clock timeout {timeout_s:.0f} s, stopping", file=sys.stderr)
                break
            for name, p in running.items():
                if name == sim_name or p.poll() is None or name in result.exited_early:
                    continue
                result.exited_early[name] = (p.returncode, round(time.monotonic() - t0, 2))
                print(f"scenario: service {name} ended during the run (exit code {p.returncode}); "
                      f"see {run_dir}/{name}.log", file=sys.stderr)
                if p.returncode not in (0, -15):
                    _tail(run_dir / f"{name}.log")
                    raise RuntimeError(f"service {name} died (exit {p.returncode})")
            time.sleep(0.1)
        result.sim_exit_ok = sim.poll() == 0
        for name, ss in samples.items():
            if len(ss) >= 4:
                (wa, ca), (wb, cb) = ss[len(ss) // 2], ss[-1]
                if wb > wa:
                    result.cpu_share_late[name] = (cb - ca) / (wb - wa)
    finally:
        result.wall_time_s = time.monotonic() - t0
        for p in running.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for name, p in running.items():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            result.returncodes[name] = p.returncode
        time.sleep(0.3)
        logger.send_signal(signal.SIGINT)
        try:
            logger.wait(timeout=5)
        except subprocess.TimeoutExpired:
            logger.kill()
        prog.stop.set()
        prog.join(timeout=2)
    return result


_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _cpu_seconds(pid: int) -> float | None:
    """utime + stime of a live process from /proc (None where there is no /proc or it has gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # fields 14 and 15 of stat(5)


def _tail(path: Path, n: int = 15) -> None:
    try:
        lines = path.read_text().splitlines()[-n:]
    except OSError:
        return
    for line in lines:
        print(f"    {line}", file=sys.stderr)
