"""Seed sweep of the in-process walk: one walk is chaotic, the mean over seeds is a measurement.

Runs `python -m services.scenario.inproc ARGS --seed N` for each seed (sensor noise makes the
seeds differ; add --state estimated --noise to the ARGS for that), a few at a time, and prints per
seed whether it fell and how many touchdowns it made, then the mean touchdowns before a fall and
the number of walks that completed. A development tool: compare two option sets on the same seeds.

    python -m services.scenario.sweep --seeds 1-10 -- --steps 10 --step-length 0.8 \\
        --state estimated --noise
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

_RESULT = re.compile(r"fell=(True|False) at (\S+)\s+touchdowns=(\d+)/(\d+)")


def parse_seeds(text: str) -> list[int]:
    """'1-4,7' -> [1, 2, 3, 4, 7]."""
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    if not out:
        raise ValueError(f"no seeds in {text!r}")
    return out


def run_one(seed: int, walk_args: list[str]) -> dict:
    cmd = [sys.executable, "-m", "services.scenario.inproc", *walk_args, "--seed", str(seed)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    m = None
    for line in p.stdout.splitlines():
        m = _RESULT.search(line) or m
    if p.returncode != 0 or m is None:
        tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
        return {"seed": seed, "error": " | ".join(tail) or f"exit {p.returncode}"}
    return {"seed": seed, "fell": m.group(1) == "True", "fell_t": m.group(2),
            "touchdowns": int(m.group(3)), "steps": int(m.group(4))}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.scenario.sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1-10", help="e.g. 1-10 or 1,3,5 (default 1-10)")
    ap.add_argument("--jobs", type=int, default=2, help="walks run at once (default 2)")
    ap.add_argument("walk_args", nargs=argparse.REMAINDER, help="-- then the inproc options")
    args = ap.parse_args(argv)
    walk_args = args.walk_args[1:] if args.walk_args[:1] == ["--"] else args.walk_args
    seeds = parse_seeds(args.seeds)
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(lambda s: run_one(s, walk_args), seeds))
    ok = [r for r in results if "error" not in r]
    for r in results:
        if "error" in r:
            print(f"seed {r['seed']:3d}: ERROR {r['error']}")
        else:
            state = f"FELL at {r['fell_t']} s" if r["fell"] else "completed"
            print(f"seed {r['seed']:3d}: {r['touchdowns']:3d}/{r['steps']} touchdowns, {state}")
    if ok:
        mean = sum(r["touchdowns"] for r in ok) / len(ok)
        done = sum(not r["fell"] for r in ok)
        print(f"mean touchdowns {mean:.2f} over {len(ok)} seeds; completed {done}/{len(ok)}")
    return 0 if len(ok) == len(results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
