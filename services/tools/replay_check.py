"""Re-run one service in lockstep on a log's inputs and compare its outputs with the logged ones:
`python -m services.tools.replay_check LOG --service stand_pd`.

The service (registry.ServiceSpec: inputs, outputs, command) is started on a private LCM URL.
The log's input events are published one at a time, in logged order; after each, the outputs
that the log shows between it and the next input (what the service answered then) are awaited
before going on, so the service sees the same sequence it saw live. Outputs are matched to the
logged ones by (channel, utime, occurrence) and their encoded bytes compared -- bit-identical
for a deterministic service. Fields listed as masked (compute times) are zeroed in both messages
first; the report says which.

Exit code 0: every logged output was reproduced identically, none missing, none extra.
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
from services.scenario.report import LogError
from services.tools import registry
from services.tools.lcmlog import read_events

REPO = Path(__file__).resolve().parents[2]


class ReplayCheckError(RuntimeError):
    pass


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
            "wall_time_s": self.wall_time_s, "note": self.note,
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

    def __init__(self, spec: registry.ServiceSpec, url: str, extra_args: list[str]):
        self.spec = spec
        env = dict(os.environ, LCM_DEFAULT_URL=url, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", *spec.argv, *extra_args, "--lcm-url", url],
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


def run_check(log_path: str | Path, spec: registry.ServiceSpec, url: str | None = None,
              max_inputs: int | None = None, timeout_s: float = 2.0, first_timeout_s: float = 20.0,
              extra_args: list[str] | None = None, progress: bool = False) -> CheckResult:  # fmt: skip
    """Feed the logged inputs of `spec` one at a time to a fresh instance and compare outputs."""
    url = url or lcm_util.unique_test_url()
    types = known_types()
    res = CheckResult(service=spec.name, log=str(log_path), note=spec.note, masked=dict(spec.masked))
    ins, outs = set(spec.inputs), set(spec.outputs)

    # steps[i] = (input event, [((channel, utime), bytes) of the outputs logged before the next input])
    steps: list[tuple] = []
    for ev in read_events(log_path):
        if ev.channel in ins:
            steps.append((ev, []))
        elif ev.channel in outs:
            if not steps:
                res.outputs_before_first_input += 1
                continue
            steps[-1][1].append(((ev.channel, peek_utime(ev.data)), ev.data))
    if not steps:
        raise ReplayCheckError(f"{log_path}: no events on the input channels {sorted(ins)} of {spec.name}")
    # An input republished unanswered (the sim repeats tick 0 until the first command: the live
    # service was not subscribed yet) is not replayed -- the live service never saw it.
    kept = []
    for i, (ev, outs_i) in enumerate(steps):
        nxt = steps[i + 1][0] if i + 1 < len(steps) else None
        if not outs_i and nxt is not None and nxt.channel == ev.channel and nxt.data == ev.data:
            res.inputs_skipped_republished += 1
        else:
            kept.append((ev, outs_i))
    steps = kept[:max_inputs] if max_inputs is not None else kept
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
    svc = _ServiceProc(spec, url, extra_args or [])
    t0 = time.monotonic()
    try:
        svc.wait_ready(first_timeout_s)
        need: dict[tuple[str, int], int] = defaultdict(int)
        given_up: set = set()
        for i, (ev, outs_i) in enumerate(steps):
            keys = [key for key, _ in outs_i]
            lc.publish(ev.channel, ev.data)
            res.inputs_published += 1
            for k in keys:
                need[k] += 1
            deadline = time.monotonic() + (first_timeout_s if i == 0 else timeout_s)
            waiting = [k for k in set(keys) if k not in given_up]
            while waiting:
                left = deadline - time.monotonic()
                if left <= 0:
                    given_up.update(waiting)  # counted as missing below; don't wait for them again
                    break
                lc.handle_timeout(max(1, int(left * 1000)))
                waiting = [k for k in waiting if len(received[k]) < need[k]]
            if progress and i % 1000 == 0:
                print(f"  {i}/{len(steps)} inputs", file=sys.stderr)
            if svc.proc.poll() is not None:
                at = f"input {i} (utime {peek_utime(ev.data)})"
                raise ReplayCheckError(f"{spec.name} died at {at}:\n{svc.tail()}")
        t_end = time.monotonic() + 0.3  # late or extra answers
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
            b = got[j]
            if masked_bytes(a, fields, types) == masked_bytes(b, fields, types):
                res.identical += 1
            else:
                diffs = field_diffs(a, b, types)
                res.mismatched.append({"channel": key[0], "utime": key[1], "fields": diffs})
        for _ in got[len(logged):]:
            res.extra.append({"channel": key[0], "utime": key[1]})
    for key, got in sorted(received.items()):
        if key not in expected:
            res.extra.extend({"channel": key[0], "utime": key[1]} for _ in got)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.tools.replay_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("log")
    ap.add_argument("--service", required=True, help=f"one of: {', '.join(registry.REGISTRY)}")
    ap.add_argument("--max-inputs", type=int, default=None, help="stop after this many input events")
    ap.add_argument("--timeout-s", type=float, default=2.0, help="wait per input for its answers [s]")
    ap.add_argument("--lcm-url", default=None, help="private URL for the re-run (default: a fresh port)")
    ap.add_argument("--json", default=None, help="write the result here")
    ap.add_argument("service_args", nargs="*", help="extra arguments for the service (after --)")
    args = ap.parse_args(argv)
    try:
        spec = registry.get(args.service)
        res = run_check(args.log, spec, args.lcm_url, args.max_inputs, args.timeout_s,
                        extra_args=args.service_args, progress=True)  # fmt: skip
    except (KeyError, LogError, ReplayCheckError) as e:
        print(f"replay-check: {e}", file=sys.stderr)
        return 2
    d = res.to_dict()
    if args.json:
        Path(args.json).write_text(json.dumps(d, indent=2) + "\n")
    masked = "; ".join(f"{c}: {', '.join(f)}" for c, f in res.masked.items()) or "none"
    print(f"replay-check {spec.name} on {args.log}")
    print(f"  inputs published {res.inputs_published}, outputs expected {res.expected}, "
          f"identical {res.identical}, mismatched {len(res.mismatched)}, missing {len(res.missing)}, "
          f"extra {len(res.extra)}  ({res.wall_time_s:.1f} s wall)")  # fmt: skip
    print(f"  masked fields (wall-clock measurements, not compared): {masked}")
    if res.inputs_skipped_republished:
        n = res.inputs_skipped_republished
        print(f"  {n} unanswered inputs, republished identically right after: not replayed")
    if res.outputs_before_first_input:
        print(f"  {res.outputs_before_first_input} logged outputs precede the first input: not compared")
    for m in res.mismatched[:5]:
        print(f"  MISMATCH {m['channel']} utime {m['utime']}: " + "; ".join(m["fields"]))
    for m in res.missing[:5]:
        print(f"  MISSING {m['channel']} utime {m['utime']}")
    for m in res.extra[:5]:
        print(f"  EXTRA {m['channel']} utime {m['utime']}")
    print("  OK: outputs reproduced" + (" bit for bit" if not res.masked else " (masked fields aside)")
          if res.ok else "  FAILED")  # fmt: skip
    return 0 if res.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
