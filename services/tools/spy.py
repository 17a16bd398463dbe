"""lcm-spy with the project's generated Java types on its CLASSPATH, so every channel decodes:
`python -m services.tools.spy [--lcm-url URL]` (what `make spy` runs).

The jar (build/lcmgen/atlas_lcm.jar) and the path of the lcm.jar it was compiled against
(build/lcmgen/lcm_jar_path) come from tools/gen_lcm_types.sh (`make types`; needs a JDK).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from services.common import lcm_util
from services.tools.lcmbin import lcm_program

REPO = Path(__file__).resolve().parents[2]
GEN = REPO / "build" / "lcmgen"


class SpyError(RuntimeError):
    pass


def type_jar(gen: Path = GEN) -> Path:
    jar = gen / "atlas_lcm.jar"
    if not jar.exists():
        raise SpyError(f"{jar} missing: run `make types` with a JDK installed (javac, jar), "
                       "e.g. apt-get install default-jdk-headless")  # fmt: skip
    return jar


def lcm_jar(gen: Path = GEN) -> Path:
    p = gen / "lcm_jar_path"
    if p.exists():
        jar = Path(p.read_text().strip())
        if jar.exists():
            return jar
    raise SpyError(f"lcm.jar not found (from {p}): run `make types`")


def classpath(gen: Path = GEN, extra: str | None = None) -> str:
    """CLASSPATH for lcm-spy: the generated types, lcm.jar, then any CLASSPATH already set."""
    parts = [str(type_jar(gen)), str(lcm_jar(gen))]
    extra = os.environ.get("CLASSPATH") if extra is None else extra
    if extra:
        parts.append(extra)
    return os.pathsep.join(parts)


def spy_command(url: str | None = None) -> list[str]:
    """The wheel's lcm-spy launcher itself (it execs java), not the .venv/bin Python wrapper."""
    return [lcm_program("lcm-spy"), f"--lcm-url={lcm_util.resolve_url(url)}"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.tools.spy", description=__doc__)
    ap.add_argument("--lcm-url", default=None)
    ap.add_argument("--print-classpath", action="store_true", help="print the CLASSPATH and exit")
    args = ap.parse_args(argv)
    try:
        cp = classpath()
    except SpyError as e:
        print(f"spy: {e}", file=sys.stderr)
        return 2
    if args.print_classpath:
        print(cp)
        return 0
    if not os.environ.get("DISPLAY"):
        print("spy: no $DISPLAY: lcm-spy is a Swing window (run it under X, or xvfb-run for a screenshot)",
              file=sys.stderr)  # fmt: skip
    cmd = spy_command(args.lcm_url)
    print(f"spy: CLASSPATH={cp}\nspy: {' '.join(cmd)}", file=sys.stderr)
    os.execvpe(cmd[0], cmd, dict(os.environ, CLASSPATH=cp))
    return 0  # not reached


if __name__ == "__main__":
    raise SystemExit(main())
