"""Two hosts: the sim (with the runner, logger and monitor) in one network namespace, the
estimator, planner and controller in another, joined by a veth pair with link-local addresses and
multicast routed over it; LCM with ttl=1 (ATLAS_LCM_LAN=1). The CI-sized walk must complete."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from services.common import lcm_util

pytestmark = pytest.mark.slow
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@pytest.fixture
def two_namespaces():
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2): network namespaces cannot be made here")
    tag = f"{os.getpid() % 100000}"
    a, b, va, vb = f"atl{tag}a", f"atl{tag}b", f"va{tag}", f"vb{tag}"
    made = _ip("netns", "add", a)
    if made.returncode != 0:
        pytest.skip(f"network namespaces cannot be made here: {made.stderr.strip()}")
    _ip("netns", "add", b)
    try:
        steps = [("link", "add", va, "type", "veth", "peer", "name", vb),
                 ("link", "set", va, "netns", a), ("link", "set", vb, "netns", b),
                 ("-n", a, "addr", "add", "169.254.77.1/30", "dev", va),
                 ("-n", b, "addr", "add", "169.254.77.2/30", "dev", vb),
                 ("-n", a, "link", "set", "lo", "up"), ("-n", b, "link", "set", "lo", "up"),
                 ("-n", a, "link", "set", va, "up"), ("-n", b, "link", "set", vb, "up"),
                 ("-n", a, "route", "add", "224.0.0.0/4", "dev", va),
                 ("-n", b, "route", "add", "224.0.0.0/4", "dev", vb)]
        for cmd in steps:
            r = _ip(*cmd)
            if r.returncode != 0:
                pytest.skip(f"`ip {' '.join(cmd)}` failed: {r.stderr.strip()}")
        yield a, b
    finally:
        _ip("netns", "del", a)
        _ip("netns", "del", b)


def test_ttl_above_zero_needs_the_opt_in(monkeypatch):
    monkeypatch.delenv(lcm_util.LAN_ENV, raising=False)
    with pytest.raises(ValueError, match="ATLAS_LCM_LAN=1"):
        lcm_util.resolve_url("udpm://239.255.76.67:7667?ttl=1")
    monkeypatch.setenv(lcm_util.LAN_ENV, "1")
    assert "ttl=1" in lcm_util.resolve_url("udpm://239.255.76.67:7667?ttl=1")


def test_walk_with_the_services_on_another_host(two_namespaces, tmp_path):
    a, b = two_namespaces
    other = f"ip netns exec {b}"
    out = tmp_path / "report.json"
    # this checkout first; a PYTHONPATH already set (the root conftest's generated types) kept after it
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, ATLAS_LCM_LAN="1", PYTHONPATH=path)
    argv = ["ip", "netns", "exec", a, sys.executable, "-m", "services.scenario", "ci_walk", "--lan",
            "--quiet", "--out", str(out)]
    for service in ("estimator", "planner", "controller"):
        argv += ["--launch-prefix", f"{service}={other}"]
    run = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["fell"] is False
    assert r["steps_planned"] >= 4 and r["steps_completed"] == r["steps_planned"]
    assert r["services_exited_early"] == {}
