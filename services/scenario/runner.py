"""Start the services of a scenario as separate OS processes on a private LCM URL, log every
channel with services.tools.logger, wait for the simulator to finish, stop the rest.

Each run gets its own folder (runs/<time>_<name>/) with lcm.log, one <service>.log per process
(its stderr/stdout) and the JSON report.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.common import lcm_util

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
    "logger": (None, 0, -5, True),
    "planner": (None, 0, -5, True),
    "monitor": (None, 0, 5, True),
    "viewer": (None, 0, 10, True),  # a browser view: last in line for the CPUs
}


def _cpu_overrides() -> dict:
    """$ATLAS_SCHED_CPUS, e.g. "estimator=1,logger=0,planner=none": CPU placements other than
    SCHED_PLAN's, for timing experiments."""
    out = {}
    for item in filter(None, os.environ.get("ATLAS_SCHED_CPUS", "").split(",")):
        name, _, cpu = item.partition("=")
        out[name.strip()] = None if cpu.strip() in ("", "none") else int(cpu)
    return out


def _policy_overrides() -> dict:
    """$ATLAS_SCHED_POLICY, e.g. "planner=idle,logger=batch": the off-chain processes' policy
    (batch | idle | other) other than SCHED_PLAN's, for timing experiments."""
    out = {}
    for item in filter(None, os.environ.get("ATLAS_SCHED_POLICY", "").split(",")):
        name, _, policy = item.partition("=")
        if policy.strip() not in ("batch", "idle", "other"):
            raise ValueError(f"ATLAS_SCHED_POLICY: {item!r}: expected NAME=batch|idle|other")
        out[name.strip()] = policy.strip()
    return out


def apply_sched(name: str, pid: int, enabled: bool = True, pin: bool = True) -> str:
    """Place process `pid` as SCHED_PLAN says (its CPU only with `pin`); returns the log line (what
    was set, or why not)."""
    if not enabled or name not in SCHED_PLAN:
        return f"sched: {name} left as started"
    cpu, prio, nice, batch = SCHED_PLAN[name]
    cpu = _cpu_overrides().get(name, cpu) if pin else None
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
    override = _policy_overrides().get(name)
    policy = (override or ("batch" if batch else "other")) if prio <= 0 else "fifo"
    if policy in ("batch", "idle") or override == "other":
        label, which = {"batch": ("SCHED_BATCH", os.SCHED_BATCH), "idle": ("SCHED_IDLE", os.SCHED_IDLE),
                        "other": ("SCHED_OTHER", os.SCHED_OTHER)}[policy]
        try:
            os.sched_setscheduler(pid, which, os.sched_param(0))
            done.append(label)
        except OSError as e:
            failed.append(f"{label}: {e.strerror}")
    if nice and policy != "idle":  # SCHED_IDLE has no nice level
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
    # --fault: what the runner did and when (kill / restart), in order
    fault_events: list[dict] = field(default_factory=list)
    interrupted: bool = False  # Ctrl-C (SIGINT) ended the run; the log and report are still written
    exited_early_sim_s: dict[str, float] = field(default_factory=dict)  # sim time each ended at [s]
    exited_early_reason: dict[str, str] = field(default_factory=dict)  # the line of its log saying why
    error: str | None = None  # why the run was stopped (a service ended abnormally); None: it was not
    # wait_ready: seconds each service took to log its ready line (None: it did not, within the wait)
    ready_s: dict[str, float | None] = field(default_factory=dict)


def run_scenario_command(args, out: Path,
                         timeout_s: float | None = None) -> tuple[dict | None, int | None, list[str]]:
    """`python -m services.scenario ARGS --quiet --out OUT` in a child process, as a user runs it:
    (its report, or None when it wrote none; its exit code, None on a timeout; the last lines of its
    output, for the reason of a missing report)."""
    cmd = [sys.executable, "-m", "services.scenario", *args, "--quiet", "--out", str(out)]
    try:
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout_s)
        rc, tail = p.returncode, (p.stderr or p.stdout).strip().splitlines()[-3:]
    except subprocess.TimeoutExpired:
        rc, tail = None, [f"no result within {timeout_s} s"]
    report = json.loads(Path(out).read_text()) if Path(out).exists() else None
    return report, rc, tail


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
        # the kernel drops the other channels: this thread is not woken 5000 times a second
        lcm_util.receive_only(lc, self.url, [lcm_util.SIM_STATUS], logging.getLogger("scenario"))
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
    faults: list | None = None,
    extra_env: dict | None = None,
    pause_for_restart: bool = False,
    launch_prefix: dict | None = None,
    wait_ready: bool = False,
) -> RunResult:
    """Run the processes; `on_started(url)` is called once all are launched (e.g. to publish a
    FOOTSTEP_PLAN). Returns when the sim process exits (or timeout_s of wall time passes).
    sched: place the processes per SCHED_PLAN (lines in <run_dir>/sched.log and on stderr); pin: with
    their CPUs (real time, where sim and chain run in parallel; in lockstep one process runs at a time
    and waking a process on the other, idle virtual CPU only adds latency).
    faults: services.scenario.faults.Fault list; the runner applies the process ones (kill, restart) at
    their sim time (followed on SIM_STATUS, 0.1 s resolution); extra_env: for the services only (the
    link faults), never for the logger. pause_for_restart (lockstep): the sim is stopped (SIGSTOP) while
    a restarted service boots, so its outage lasts the fault's DOWN_S of sim time, not its start-up.
    launch_prefix: {service: argv} put before that service's command (another host's network
    namespace, for instance). wait_ready: the sim is started only once every service of READY_LINES
    has logged its line (subscribed), so no service misses the start of the run's traffic (the sim's
    first tick, the first FOOTSTEP_PLAN) and a replay of the log gives it exactly what it saw.

    Every process's exact command line and the behaviour-changing environment are recorded before
    anything starts: <run_dir>/services.json and one RUN_CONFIG message, the log's first
    (services/scenario/run_config.py)."""
    lcm_log = run_dir / "lcm.log"
    env = dict(os.environ, LCM_DEFAULT_URL=url, PYTHONUNBUFFERED="1")
    service_env = dict(env, **(extra_env or {}))
    ready = run_dir / ".logger_ready"
    ready.unlink(missing_ok=True)
    logger = subprocess.Popen(
        [sys.executable, "-m", "services.tools.logger", "--lcm-url", url, "--flush-interval-ms", "200",
         "--ready-file", str(ready), str(lcm_log)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(run_dir / "logger.log", "w"),
    )
    sched_lines = [apply_sched("logger", logger.pid, sched, pin)]
    prog = Progress(url, duration_s, enabled=progress)
    prog.start()
    deadline = time.monotonic() + 20.0  # the logger receives before anything is published
    while not ready.exists() and logger.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    if not ready.exists():
        logger.kill()
        prog.stop.set()
        raise RuntimeError(f"the logger did not start: see {run_dir / 'logger.log'}")
    ready.unlink()
    running: dict[str, subprocess.Popen] = {}
    t0 = time.monotonic()
    result = RunResult(run_dir=run_dir, lcm_log=lcm_log)
    sim_name = None
    specs = {spec.name: spec for spec in procs}

    def command(spec: ProcSpec) -> tuple[list[str], list[str]]:
        return (launch_prefix or {}).get(spec.name, []), [sys.executable, "-m", *spec.argv, "--lcm-url", url]

    def start(spec: ProcSpec, mode: str = "w") -> subprocess.Popen:
        out = open(run_dir / f"{spec.name}.log", mode)
        prefix, argv = command(spec)
        return subprocess.Popen([*prefix, *argv], env=service_env, cwd=REPO, stdout=out,
                                stderr=subprocess.STDOUT)

    from services.scenario import run_config

    cfg = run_config.build([(p.name, command(p)[1], command(p)[0], p.is_sim) for p in procs], url,
                           service_env, REPO)
    run_config.write(run_dir, cfg)
    run_config.publish(url, cfg)  # the logger is receiving: the log's first message

    pending = sorted((f for f in faults or () if f.is_process), key=lambda f: f.t_s)
    restarts: list[tuple[float, str, str]] = []  # (sim time, service, spec) of the starts still due
    killed: set[str] = set()  # services down by a fault: their exit is not "early"
    try:
        for spec in sorted(procs, key=lambda s: s.is_sim):  # services first, the sim last
            if spec.is_sim and wait_ready:
                result.ready_s = _wait_all_ready(running, run_dir)
                if progress or None in result.ready_s.values():
                    late = [n for n, t in result.ready_s.items() if t is None]
                    print(f"  services ready in {max([0.0, *filter(None, result.ready_s.values())]):.1f} s"
                          + (f"; NOT confirmed: {', '.join(late)}" if late else ""), file=sys.stderr)
            running[spec.name] = start(spec)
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
        pids = dict({n: p.pid for n, p in running.items()}, **{"logger": logger.pid})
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
            t_sim = prog.last_t
            while pending and t_sim >= pending[0].t_s:
                f = pending.pop(0)
                p = running[f.service]
                if p.poll() is None:
                    p.kill()
                    p.wait()
                killed.add(f.service)
                wall = round(time.monotonic() - t0, 2)
                result.fault_events.append({"spec": f.spec, "action": "kill", "service": f.service,
                                            "sim_s": round(t_sim, 3), "wall_s": wall,
                                            "exit_code": p.returncode})
                if progress:
                    print(f"  fault {f.spec}: {f.service} killed at sim {t_sim:.2f} s", file=sys.stderr)
                if f.kind == "restart":
                    restarts.append((f.t_s + f.down_s, f.service, f.spec))
            for item in [r for r in restarts if t_sim >= r[0]]:
                restarts.remove(item)
                _, name, fspec = item
                if pause_for_restart:
                    sim.send_signal(signal.SIGSTOP)
                log_path = run_dir / f"{name}.log"
                skip = log_path.stat().st_size if log_path.exists() else 0
                running[name] = start(specs[name], "a")
                if pause_for_restart:
                    _wait_ready(name, log_path, skip, running[name])
                    sim.send_signal(signal.SIGCONT)
                pids[name] = running[name].pid
                killed.discard(name)
                wall = round(time.monotonic() - t0, 2)
                result.fault_events.append({"spec": fspec, "action": "restart", "service": name,
                                            "sim_s": round(t_sim, 3), "wall_s": wall})
                if progress:
                    print(f"  fault {fspec}: {name} started again at sim {t_sim:.2f} s", file=sys.stderr)
            for name, p in running.items():
                if name == sim_name or p.poll() is None or name in result.exited_early or name in killed:
                    continue
                result.exited_early[name] = (p.returncode, round(time.monotonic() - t0, 2))
                result.exited_early_sim_s[name] = round(t_sim, 3)
                result.exited_early_reason[name] = _reason(run_dir / f"{name}.log")
                if p.returncode not in (0, -15):  # the run stops; the report is still written
                    result.error = (f"service {name} exited with code {p.returncode}: "
                                    f"{result.exited_early_reason[name]} (log: {run_dir}/{name}.log)")
            if result.error is not None:
                break
            time.sleep(0.1)
        result.sim_exit_ok = sim.poll() == 0
        for name, ss in samples.items():
            if len(ss) >= 4:
                (wa, ca), (wb, cb) = ss[len(ss) // 2], ss[-1]
                if wb > wa:
                    result.cpu_share_late[name] = (cb - ca) / (wb - wa)
    except KeyboardInterrupt:
        # Ctrl-C: the terminal sent SIGINT to the whole process group; stop in the usual order (the
        # services, then the logger) so that the log is complete up to here and the report says so
        result.interrupted = True
        print("scenario: interrupted (Ctrl-C); stopping the stack, keeping the log", file=sys.stderr)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut the clean-up short
        result.wall_time_s = time.monotonic() - t0
        for p in running.values():
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)  # a sim paused for a restart must see the SIGTERM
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
        signal.signal(signal.SIGINT, signal.default_int_handler)
    return result


_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _cpu_seconds(pid: int) -> float | None:
    """utime + stime of a live process from /proc (None where there is no /proc or it has gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # fields 14 and 15 of stat(5)


# a line each service logs once it has subscribed to its inputs (the runner's restart waits for it)
READY_LINES = {"estimator": "estimating from", "planner": "planner up", "controller": "QP controller",
               "stand_pd": "holding the nominal posture", "monitor": ""}


def _wait_ready(name: str, log_path: Path, skip: int, proc: subprocess.Popen, timeout_s: float = 60.0):
    marker = READY_LINES.get(name)
    t_end = time.monotonic() + (timeout_s if marker else 3.0)
    while time.monotonic() < t_end and proc.poll() is None:
        if marker:
            try:
                with open(log_path, "rb") as f:
                    f.seek(skip)
                    if marker.encode() in f.read():
                        time.sleep(0.2)  # its receive filter and set-up after the line
                        return
            except OSError:
                pass
        time.sleep(0.05)


def _wait_all_ready(running: dict, run_dir: Path, timeout_s: float = 120.0) -> dict[str, float | None]:
    """Wait until every started service with a READY_LINES marker has logged it (or exited, or
    timeout_s passed); {name: seconds it took, None if not seen}."""
    t0 = time.monotonic()
    waiting = {n for n in running if READY_LINES.get(n)}
    out: dict[str, float | None] = {n: None for n in waiting}
    while waiting and time.monotonic() - t0 < timeout_s:
        for name in list(waiting):
            try:
                seen = READY_LINES[name].encode() in (run_dir / f"{name}.log").read_bytes()
            except OSError:
                seen = False
            if seen:
                out[name] = round(time.monotonic() - t0, 2)
                waiting.discard(name)
            elif running[name].poll() is not None:
                waiting.discard(name)  # ended: the run's loop reports it
        time.sleep(0.05)
    if any(v is not None for v in out.values()):
        time.sleep(0.2)  # their receive filters and set-up after the line, as _wait_ready
    return out


def _reason(path: Path) -> str:
    """The last line of a service's log that says why it stopped (an error line, else its last line)."""
    try:
        lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    except OSError:
        return "(no log)"
    for ln in reversed(lines):
        if "error" in ln.lower() or "refus" in ln.lower():
            return ln
    return lines[-1] if lines else "(empty log)"
