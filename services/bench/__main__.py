"""Run the benchmarks: `python -m services.bench [--only NAME ...] [--out PATH]`.

Each module services/bench/<name>_bench.py exports run() -> dict. Timings are p50/p99/max; the
machine is shared and noisy, so compare ratios, and never assert timings in tests.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
from pathlib import Path

import services.bench as pkg


def _rows(prefix, obj, out):
    if isinstance(obj, dict) and {"p50", "p99", "max"} <= set(obj):
        out.append((prefix, obj["p50"], obj["p99"], obj["max"]))
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _rows(f"{prefix}.{k}" if prefix else k, v, out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.bench")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--out", type=Path, default=Path("build/bench.json"))
    args = ap.parse_args(argv)
    names = sorted(m.name for m in pkgutil.iter_modules(pkg.__path__) if m.name.endswith("_bench"))
    if args.only:
        names = [n for n in names if any(o in n for o in args.only)]
    results = {}
    for n in names:
        print(f"bench {n} ...", file=sys.stderr, flush=True)
        mod = importlib.import_module(f"services.bench.{n}")
        results[n.removesuffix("_bench")] = mod.run()
    print(json.dumps(results, indent=2, default=float))
    rows = []
    _rows("", results, rows)
    if rows:
        w = max(len(r[0]) for r in rows)
        print(f"\n{'timing':<{w}}  {'p50':>10} {'p99':>10} {'max':>10}")
        for name, p50, p99, mx in rows:
            print(f"{name:<{w}}  {p50:10.3f} {p99:10.3f} {mx:10.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
