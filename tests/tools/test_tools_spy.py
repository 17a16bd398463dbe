"""lcm-spy decodes every channel: each generated type's class is in the jar, lcm-spy's own type
database (lcm.spy.LCMTypeDatabase) finds it by the fingerprint the Python code writes, and the
real lcm-spy window starts under Xvfb with the project's types found."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.monitor.core import known_types
from services.tools import spy

REPO = Path(__file__).resolve().parents[2]
TYPES = sorted(p.stem for p in (REPO / "lcmtypes").glob("*.lcm"))


def _need_jar() -> Path:
    if shutil.which("javac") is None or shutil.which("jar") is None:
        pytest.skip("no JDK (javac, jar): the Java types for lcm-spy are not built on this machine")
    try:
        return spy.type_jar()
    except spy.SpyError as e:  # a JDK is there, so `make types` must have built it
        pytest.fail(str(e))


def test_every_generated_type_is_in_the_jar():
    jar = _need_jar()
    r = subprocess.run(["jar", "tf", str(jar)], capture_output=True, text=True, check=True)
    listing = r.stdout.split()
    assert len(TYPES) == len(known_types()) >= 11
    for name in TYPES:
        assert f"atlas_lcm/{name}.class" in listing, name
    cp = spy.classpath(extra="")
    assert cp.split(os.pathsep) == [str(jar), str(spy.lcm_jar())]


JAVA_CHECK = """
import java.util.*;
public class SpyTypeCheck {
    public static void main(String[] args) {
        lcm.spy.LCMTypeDatabase db = new lcm.spy.LCMTypeDatabase();
        for (String a : args) {
            String[] kv = a.split("=");
            Class c = db.getClassByFingerprint(Long.parseUnsignedLong(kv[1], 16));
            System.out.println(kv[0] + " " + (c == null ? "MISSING" : c.getName()));
        }
    }
}
"""


def test_lcm_spy_type_database_resolves_every_python_fingerprint(tmp_path):
    """Headless: the class lcm-spy uses to pick a decoder, on the CLASSPATH that `make spy` sets."""
    _need_jar()
    src = tmp_path / "SpyTypeCheck.java"
    src.write_text(JAVA_CHECK)
    cp = spy.classpath(extra="")
    subprocess.run(["javac", "-cp", cp, "-d", str(tmp_path), str(src)], check=True, capture_output=True)
    args = [f"{cls.__name__}={cls._get_packed_fingerprint().hex()}" for cls in known_types().values()]
    env = dict(os.environ, CLASSPATH=cp + os.pathsep + str(tmp_path))
    out = subprocess.run(["java", "-Djava.awt.headless=true", "SpyTypeCheck", *args], env=env,
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    found = dict(line.split() for line in out.stdout.splitlines() if line.split()[0] in TYPES)
    assert "MISSING" not in out.stdout, out.stdout
    assert found == {n: f"atlas_lcm.{n}" for n in TYPES}


@pytest.mark.slow
def test_lcm_spy_starts_under_xvfb_and_finds_the_types(tmp_path):
    _need_jar()
    if shutil.which("Xvfb") is None:
        pytest.skip("no Xvfb (apt-get install -y xvfb): lcm-spy needs a display")
    display = f":{90 + os.getpid() % 100}"
    xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    proc = None
    try:
        time.sleep(1.0)
        assert xvfb.poll() is None, "Xvfb did not start"
        from services.common.lcm_util import unique_test_url

        env = dict(os.environ, DISPLAY=display)
        env.pop("CLASSPATH", None)
        proc = subprocess.Popen([sys.executable, "-m", "services.tools.spy", "--lcm-url", unique_test_url()],
                                cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, start_new_session=True)  # fmt: skip
        lines: list[str] = []
        t_end = time.monotonic() + 40
        while time.monotonic() < t_end:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.strip())
            if "LCM types" in line:
                break
        text = "\n".join(lines)
        found = [s for s in lines if s.startswith("Found") and "LCM types" in s]
        assert found, f"lcm-spy did not list its types:\n{text}"
        assert int(found[0].split()[1]) >= len(TYPES), text
        time.sleep(1.0)
        assert proc.poll() is None, f"lcm-spy exited:\n{text}"
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        xvfb.terminate()
        xvfb.wait(timeout=10)
