"""Re-run services in lockstep on a log's inputs and compare their outputs with the logged ones:
`python -m services.tools.replay_check LOG [--service all|controller|estimator|planner|stand_pd]`.

The command line comes from the run itself: the scenario runner records every process's exact
command line and behaviour-changing environment in the log (one RUN_CONFIG message) and in
services.json beside it (services/scenario/run_config.py). The service is started so -- the same
module and options, the same ATLAS_* / NUMBA_* / thread variables -- on a private LCM URL, with the
variables naming output files (counters, the planner's checkpoint) pointed into a scratch folder.
`--registry` instead uses registry.py's default command (for logs without a record).

The log's input events of the service (its channels follow from its options) are published one at
a time, in logged order; after each, the outputs that the log shows between it and the next input
(what the service answered then) are awaited before going on, so the service sees the same sequence
it saw live. Outputs are matched to the logged ones by (channel, utime, occurrence) and their
encoded bytes compared -- bit-identical for a deterministic service. Fields listed as masked
(compute times, wall clock) are zeroed in both messages first; the report says which.

Exit code 0: every logged output was reproduced identically, none missing, none extra (for every
service checked).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from services.common import lcm_util
from services.monitor.core import known_types, peek_utime
from services.scenario import run_config
from services.scenario.report import LogError
from services.tools import registry
from services.tools.lcmlog import read_events

REPO = Path(__file__).resolve().parents[2]


class ReplayCheckError(RuntimeError):
    pass


# after its ready line a service may still be opening a socket (the planner's batch receiver opens
# at its first read) [s]
READY_SETTLE_S = 0.3
FINAL_WAIT_S = 0.3  # after the last input: late or extra answers [s]
MAX_TIMEOUTS_IN_A_ROW = 10  # inputs in a row whose awaited answers did not come: the replay stops


@dataclass
class CheckResult:
    service: str
    log: str
    inputs_published: int = 0
    expected: int = 0
    identical: int = 0
    mismatched: list = field(default_factory=list)  # dicts: channel, utime, fields
    missing: list = field(default_factory=list)  # (channel, utime)
    extra: list = field(default_factory=list)
    masked: dict = field(default_factory=dict)
    outputs_before_first_input: int = 0
    inputs_skipped_republished: int = 0
    wall_time_s: float = 0.0
    note: str = ""
    command: list = field(default_factory=list)  # what was started (after `python -m`)
    notes: list = field(default_factory=list)  # facts about the log that bear on the result

    @property
    def ok(self) -> bool:
        return self.expected > 0 and not self.mismatched and not self.missing and not self.extra

    def to_dict(self) -> dict:
        return {
            "service": self.service, "log": self.log, "ok": self.ok,
            "inputs_published": self.inputs_published, "expected_outputs": self.expected,
            "identical": self.identical, "mismatched": len(self.mismatched), "missing": len(self.missing),
            "extra": len(self.extra), "first_mismatches": self.mismatched[:10],
            "first_missing": self.missing[:10], "first_extra": self.extra[:10],
            "masked_fields": self.masked, "outputs_before_first_input": self.outputs_before_first_input,
            "inputs_skipped_republished": self.inputs_skipped_republished,
            "wall_time_s": self.wall_time_s, "note": self.note, "command": self.command,
            "notes": self.notes,
        }  # fmt: skip


def _zero_like(v):
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return type(v)(0)
    if isinstance(v, str):
        return ""
    if isinstance(v, (list, tuple)):
        return [_zero_like(x) for x in v]
    return v


def masked_bytes(data: bytes, fields: tuple[str, ...], types: dict) -> bytes:
    """The message re-encoded with `fields` zeroed (top-level fields of its type)."""
    if not fields:
        return data
    cls = types.get(data[:8])
    if cls is None:
        return data
    m = cls.decode(data)
    for f in fields:
        setattr(m, f, _zero_like(getattr(m, f)))
    return m.encode()


def _flat(v):
    if isinstance(v, (list, tuple)):
        out = []
        for x in v:
            out.extend(_flat(x))
        return out
    return [v]


def field_diffs(a: bytes, b: bytes, types: dict, limit: int = 6) -> list[str]:
    """Which fields differ between two encodings of one type, with the largest difference."""
    if a[:8] != b[:8]:
        return [f"type differs: fingerprint {a[:8].hex()} vs {b[:8].hex()}"]
    cls = types.get(a[:8])
    if cls is None:
        return ["unknown type"]
    try:
        ma, mb = cls.decode(a), cls.decode(b)
    except ValueError as e:
        return [f"cannot decode: {e}"]
    out = []
    for name in cls.__slots__:
        va, vb = getattr(ma, name), getattr(mb, name)
        if va == vb:
            continue
        fa, fb = _flat(va), _flat(vb)
        if len(fa) == len(fb) and all(isinstance(x, (int, float)) for x in fa + fb):
            diffs = [abs(x - y) for x, y in zip(fa, fb, strict=True)]
            k = max(range(len(diffs)), key=diffs.__getitem__)
            d = diffs[k]
            out.append(f"{name}[{k}]: logged {fa[k]!r} replayed {fb[k]!r} (|diff| {d:.3g})")
        else:
            out.append(f"{name}: logged {str(va)[:60]} replayed {str(vb)[:60]}")
        if len(out) >= limit:
            break
    return out


class _ServiceProc:
    """The service under test as a subprocess; its output is kept for error messages."""

    def __init__(self, spec: registry.ServiceSpec, url: str, extra_args: list[str],
                 env: dict | None = None, python: str | None = None):
        self.spec = spec
        if env is None:  # this shell's environment
            env = dict(os.environ)
        else:  # exactly the given behaviour variables (a run's record), the rest from this shell
            env = dict({k: v for k, v in os.environ.items() if k not in run_config.behaviour_env(os.environ)},
                       **env)
        env.update(LCM_DEFAULT_URL=url, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [python or sys.executable, "-m", *spec.argv, *extra_args, "--lcm-url", url],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self.ready = threading.Event()
        self._pat = re.compile(spec.ready_pattern) if spec.ready_pattern else None
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if self._pat is not None and self._pat.search(line):
                self.ready.set()

    def wait_ready(self, timeout_s: float) -> None:
        if self._pat is None:
            t_end = time.monotonic() + self.spec.startup_s
            while time.monotonic() < t_end:
                self._check_alive()
                time.sleep(0.05)
            return
        t_end = time.monotonic() + timeout_s
        while not self.ready.wait(0.05):
            self._check_alive()
            if time.monotonic() > t_end:
                raise ReplayCheckError(f"{self.spec.name} did not print /{self.spec.ready_pattern}/ within "
                                       f"{timeout_s:.0f} s:\n{self.tail()}")  # fmt: skip
        time.sleep(READY_SETTLE_S)

    def _check_alive(self):
        if self.proc.poll() is not None:
            time.sleep(0.1)
            code = self.proc.returncode
            raise ReplayCheckError(f"{self.spec.name} exited with code {code}:\n{self.tail()}")

    def tail(self, n: int = 15) -> str:
        return "\n".join("    " + s for s in self.lines[-n:])

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def send_order(events: list, res: CheckResult | None = None) -> list:
    """The events in the order they were sent. The stack's logger stamps every event with the kernel's
    receive timestamp of its datagram, which on this host's loopback is taken when the sender hands
    it over (before it is queued for delivery), so a message a service sent in answer to another
    always carries the later stamp. The order the logger read them in can differ: delivery to its
    socket lags now and then (measured: one tick of a 6.5 s walk had its ATLAS_STATE logged before the
    ATLAS_SENSORS it answers), and replayed in that order the service would see an output's cause
    after the output. Equal stamps keep the logged order."""
    out = sorted(events, key=lambda e: e.timestamp_us)  # stable
    moved = sum(1 for a, b in zip(events, out, strict=True) if a is not b)
    if moved and res is not None:
        res.notes.append(f"{moved} events replayed in send order (their stamps), not in the order the "
                         "logger read them")
    return out


def _utime_or_none(data: bytes) -> int | None:
    try:
        return peek_utime(data)
    except ValueError:
        return None


def _note_unmatched_outputs(steps: list, answered: set, res: CheckResult) -> None:
    """Outputs with a utime no logged input on an answered channel carries: the input went past the
    logger (a datagram it lost), or the service answered a tick by itself (the controller's watchdog)."""
    if not answered:
        return
    have = {_utime_or_none(ev.data) for ev, _ in steps if ev.channel in answered}
    lone = sorted({key[1] for _, outs_i in steps for key, _ in outs_i} - have)
    if lone:
        res.notes.append(f"outputs at {len(lone)} utimes (first {lone[0]}) answer no logged input on "
                         f"{', '.join(sorted(answered))}: the logger lost that input, or the service "
                         "answered without one (the controller's watchdog)")


def run_check(log_path: str | Path, spec: registry.ServiceSpec, url: str | None = None,
              max_inputs: int | None = None, timeout_s: float = 2.0, first_timeout_s: float = 20.0,
              extra_args: list[str] | None = None, progress: bool = False, env: dict | None = None,
              python: str | None = None) -> CheckResult:  # fmt: skip
    """Feed the logged inputs of `spec` one at a time to a fresh instance and compare outputs.
    env: the behaviour variables to start it with (None: this shell's environment)."""
    url = url or lcm_util.unique_test_url()
    types = known_types()
    res = CheckResult(service=spec.name, log=str(log_path), note=spec.note, masked=dict(spec.masked),
                      command=[*spec.argv, *(extra_args or [])])
    ins, outs = set(spec.inputs), set(spec.outputs)

    # steps[i] = (input event, [((channel, utime), bytes) of the outputs logged before the next input])
    steps: list[tuple] = []
    for ev in send_order([e for e in read_events(log_path) if e.channel in ins or e.channel in outs], res):
        if ev.channel in ins:
            steps.append((ev, []))
        elif ev.channel in outs:
            if not steps:
                res.outputs_before_first_input += 1
                continue
            steps[-1][1].append(((ev.channel, peek_utime(ev.data)), ev.data))
    if not steps:
        raise ReplayCheckError(f"{log_path}: no events on the input channels {sorted(ins)} of {spec.name}")
    # An input republished unanswered on a channel the service answers every message of (the sim
    # repeats tick 0 until the first command: the live service was not subscribed yet) is not
    # replayed -- the live service never saw it. It is unanswered, and the same bytes come again on
    # its channel before the service's next output.
    answered = set(spec.answered_inputs)
    kept = []
    for i, (ev, outs_i) in enumerate(steps):
        again = False
        if not outs_i and ev.channel in answered:
            for nxt, outs_n in steps[i + 1:]:
                if nxt.channel == ev.channel:
                    again = nxt.data == ev.data
                    break
                if outs_n:
                    break
        if again:
            res.inputs_skipped_republished += 1
        else:
            kept.append((ev, outs_i))
    steps = kept[:max_inputs] if max_inputs is not None else kept
    _note_unmatched_outputs(steps, answered, res)
    expected: dict[tuple[str, int], list[bytes]] = defaultdict(list)
    for _, outs_i in steps:
        for key, data in outs_i:
            expected[key].append(data)
    res.expected = sum(len(v) for v in expected.values())

    import lcm

    lc = lcm.LCM(url)
    received: dict[tuple[str, int], list[bytes]] = defaultdict(list)
    for ch in outs:
        lc.subscribe(re.escape(ch), lambda c, d: received[(c, peek_utime(d))].append(bytes(d)))
    svc = _ServiceProc(spec, url, extra_args or [], env, python)
    t0 = time.monotonic()
    try:
        svc.wait_ready(first_timeout_s)
        need: dict[tuple[str, int], int] = defaultdict(int)
        given_up: set = set()
        timeouts_in_a_row = 0
        for i, (ev, outs_i) in enumerate(steps):
            keys = [key for key, _ in outs_i]
            lc.publish(ev.channel, ev.data)
            res.inputs_published += 1
            for k in keys:
                need[k] += 1
            # the first answer may take a while (the service's first numba call, pinocchio's set-up)
            deadline = time.monotonic() + (timeout_s if received else first_timeout_s)
            waiting = [k for k in set(keys) if k not in given_up]
            while waiting:
                left = deadline - time.monotonic()
                if left <= 0:
                    given_up.update(waiting)  # counted as missing below; don't wait for them again
                    break
                lc.handle_timeout(max(1, int(left * 1000)))
                waiting = [k for k in waiting if len(received[k]) < need[k]]
            timeouts_in_a_row = timeouts_in_a_row + 1 if waiting else 0
            if progress and i % 2000 == 0:
                print(f"  {spec.name}: {i}/{len(steps)} inputs", file=sys.stderr)
            if svc.proc.poll() is not None:
                at = f"input {i} (utime {peek_utime(ev.data)})"
                raise ReplayCheckError(f"{spec.name} died at {at}:\n{svc.tail()}")
            if timeouts_in_a_row >= MAX_TIMEOUTS_IN_A_ROW:
                res.notes.append(f"stopped after input {i} of {len(steps)} (utime {peek_utime(ev.data)}): "
                                 f"the last {timeouts_in_a_row} inputs went unanswered; the outputs still "
                                 "expected are counted as missing")
                break
        # late or extra answers; below a wall-clock timer of the service's own (a resend), if it has one
        final = FINAL_WAIT_S if spec.idle_timer_s is None else min(FINAL_WAIT_S, 0.5 * spec.idle_timer_s)
        t_end = time.monotonic() + final
        while time.monotonic() < t_end:
            lc.handle_timeout(50)
    finally:
        res.wall_time_s = time.monotonic() - t0
        svc.stop()

    for key, logged in sorted(expected.items()):
        got = received.get(key, [])
        fields = spec.masked.get(key[0], ())
        for j, a in enumerate(logged):
            if j >= len(got):
                res.missing.append({"channel": key[0], "utime": key[1]})
                continue
            ma, mb = masked_bytes(a, fields, types), masked_bytes(got[j], fields, types)
            if ma == mb:
                res.identical += 1
            else:
                diffs = field_diffs(ma, mb, types)  # the compared fields only
                res.mismatched.append({"channel": key[0], "utime": key[1], "fields": diffs})
        for _ in got[len(logged):]:
            res.extra.append({"channel": key[0], "utime": key[1]})
    for key, got in sorted(received.items()):
        if key not in expected:
            res.extra.extend({"channel": key[0], "utime": key[1]} for _ in got)
    return res


SERVICES = ("controller", "estimator", "planner", "stand_pd")  # what replay-check re-runs
NOT_REPLAYED = {"sim": "the plant: its inputs are the commands, its outputs physics",
                "monitor": "its outputs are wall-clock measurements of the others",
                "viewer": "it publishes nothing"}
WATCHDOG_COUNTERS = ("plan_wait_timeouts", "state_lost_events", "hold_ticks", "damping_ticks",
                     "commands_resent")


def live_notes(cfg: dict, svc: dict, log_path: Path) -> list[str]:
    """What the record and the run folder say that bears on reproducing this service."""
    notes = []
    if cfg.get("mode") == "realtime":
        notes.append("REAL-TIME run: live, the services worked on wall-clock deadlines and on their newest "
                     "input (the controller answered only the newest queued state, the estimator published "
                     "the newest of several samples); the lockstep replay gives every input in turn and "
                     "does not reproduce that: mismatches here are expected, not a defect")
    if svc.get("launch_prefix"):
        notes.append(f"started live through {' '.join(svc['launch_prefix'])}; replayed here without it")
    now = run_config.code_version(REPO)
    then = cfg.get("code") or {}
    if then.get("commit") != now.get("commit") or then.get("dirty") or now.get("dirty"):
        notes.append(f"code: the run was {then.get('commit')}{' with changes' if then.get('dirty') else ''}, "
                     f"this checkout is {now.get('commit')}{' with changes' if now.get('dirty') else ''}")
    rules = (cfg.get("env") or {}).get("ATLAS_LINK_FAULTS")
    if rules:
        notes.append("link faults: replayed with the run's seeded rules (drops and corruptions repeat; a "
                     "delay is wall clock)")
    extra = run_config.current_env_differences(cfg)
    if extra:
        notes.append(f"set in this shell, not in the run, not passed on: {', '.join(extra)}")
    counters = log_path.parent / "counters" / f"{svc['name']}.json"
    if counters.exists():
        try:
            c = json.loads(counters.read_text())
        except json.JSONDecodeError:
            c = {}
        fired = {k: c[k] for k in WATCHDOG_COUNTERS if c.get(k)}
        if fired:
            notes.append("live, the service acted on wall-clock timeouts (" + ", ".join(
                f"{k} {v}" for k, v in fired.items()) + "): the ticks concerned depend on the machine's "
                "timing and are not reproducible")
    return notes


def check_recorded(log_path: str | Path, name: str, url: str | None = None, max_inputs: int | None = None,
                   timeout_s: float = 2.0, extra_args: list[str] | None = None,
                   progress: bool = False) -> CheckResult:
    """Replay service `name` with the command line and environment the run recorded (RUN_CONFIG in
    the log, else services.json beside it)."""
    import tempfile

    log_path = Path(log_path)
    cfg, where = run_config.load(log_path)
    svc = run_config.service(cfg, name)
    spec = registry.from_command(name, run_config.module_argv(svc["argv"]))
    python = svc["argv"][0] if svc["argv"] and Path(svc["argv"][0]).exists() else None
    notes = [f"command line from {where}"] + live_notes(cfg, svc, log_path)
    if python is None:
        notes.append(f"the run's interpreter {svc['argv'][0]!r} is not here: {sys.executable} instead")
    with tempfile.TemporaryDirectory(prefix="replay-check-") as scratch:
        env = run_config.replay_env(cfg, Path(scratch))
        res = run_check(log_path, spec, url, max_inputs, timeout_s, extra_args=extra_args, progress=progress,
                        env=env, python=python)
    res.notes[:0] = notes
    return res


def print_result(res: CheckResult) -> None:
    masked = "; ".join(f"{c}: {', '.join(f)}" for c, f in res.masked.items()) or "none"
    print(f"replay-check {res.service} on {res.log}")
    print(f"  command: python -m {' '.join(res.command)}")
    print(f"  inputs published {res.inputs_published}, outputs expected {res.expected}, "
          f"identical {res.identical}, mismatched {len(res.mismatched)}, missing {len(res.missing)}, "
          f"extra {len(res.extra)}  ({res.wall_time_s:.1f} s wall)")  # fmt: skip
    print(f"  masked fields (wall-clock measurements, not compared): {masked}")
    for n in res.notes:
        print(f"  note: {n}")
    if res.inputs_skipped_republished:
        n = res.inputs_skipped_republished
        print(f"  {n} unanswered inputs, republished identically before the next answer: not replayed")
    if res.outputs_before_first_input:
        print(f"  {res.outputs_before_first_input} logged outputs precede the first input: not compared")
    for m in res.mismatched[:5]:
        print(f"  MISMATCH {m['channel']} utime {m['utime']}: " + "; ".join(m["fields"]))
    for m in res.missing[:5]:
        print(f"  MISSING {m['channel']} utime {m['utime']}")
    for m in res.extra[:5]:
        print(f"  EXTRA {m['channel']} utime {m['utime']}")
    aside = " (masked fields aside)" if res.masked else ""
    print(f"  OK: outputs reproduced bit for bit{aside}" if res.ok else "  FAILED")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.tools.replay_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("log")
    ap.add_argument("--service", default="all",
                    help=f"all (default: every service of the run that can be replayed) or one of: "
                         f"{', '.join(SERVICES)}; with --registry: {', '.join(registry.REGISTRY)}")
    ap.add_argument("--registry", action="store_true",
                    help="start the service with registry.py's default command instead of the run's own "
                         "(a log without a RUN_CONFIG record)")
    ap.add_argument("--max-inputs", type=int, default=None, help="stop after this many input events")
    ap.add_argument("--timeout-s", type=float, default=2.0, help="wait per input for its answers [s]")
    ap.add_argument("--lcm-url", default=None, help="private URL for the re-run (default: a fresh port)")
    ap.add_argument("--json", default=None, help="write the result(s) here")
    ap.add_argument("service_args", nargs="*", help="extra arguments for the service (after --)")
    args = ap.parse_args(argv)
    results = []
    try:
        if args.registry:
            if args.service == "all":
                raise ReplayCheckError("--registry needs one --service")
            names = [args.service]
        elif args.service == "all":
            cfg, _ = run_config.load(args.log)
            started = [s["name"] for s in cfg["services"]]
            names = [n for n in started if n in SERVICES]
            skipped = [f"{n} ({NOT_REPLAYED.get(n, 'replay-check does not know it')})"
                       for n in started if n not in SERVICES]
            if skipped:
                print(f"replay-check: not replayed: {'; '.join(skipped)}")
        else:
            names = [args.service]
        for name in names:
            if args.registry:
                res = run_check(args.log, registry.get(name), args.lcm_url, args.max_inputs, args.timeout_s,
                                extra_args=args.service_args, progress=True)  # fmt: skip
                res.notes.insert(0, "registry.py's default command, not necessarily the run's (--registry)")
            else:
                res = check_recorded(args.log, name, args.lcm_url, args.max_inputs, args.timeout_s,
                                     args.service_args, progress=True)
            print_result(res)
            results.append(res)
    except (KeyError, LogError, ReplayCheckError, run_config.RunConfigError) as e:
        print(f"replay-check: {e}", file=sys.stderr)
        return 2
    if args.json:
        d = [r.to_dict() for r in results]
        Path(args.json).write_text(json.dumps(d[0] if len(d) == 1 and args.service != "all" else d,
                                              indent=2) + "\n")
    if len(results) > 1:
        print("service     identical  mismatched  missing  extra  result")
        for r in results:
            print(f"{r.service:<11} {r.identical:>9}  {len(r.mismatched):>10}  {len(r.missing):>7}  "
                  f"{len(r.extra):>5}  {'OK' if r.ok else 'FAILED'}")
    return 0 if results and all(r.ok for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
