"""Ctrl-C on the scenario command: the stack stops in order, the LCM log stays readable and the report
says the run was interrupted (exit code 130)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


@pytest.mark.slow
def test_ctrl_c_leaves_a_readable_log_and_an_interrupted_report(tmp_path):
    from services.scenario import report as report_mod

    out, err = tmp_path / "r.json", tmp_path / "stderr.txt"
    # a new session: SIGINT to its group is what a terminal's Ctrl-C sends (every process of the run)
    with open(err, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "services.scenario", "stand_pd", "--duration", "60",
                                 "--out", str(out)], start_new_session=True, stdout=subprocess.DEVNULL,
                                stderr=f)
    try:
        log, t_end = None, time.monotonic() + 120
        while time.monotonic() < t_end:
            time.sleep(0.5)
            m = re.search(r"run folder (\S+)", err.read_text())
            log = Path(m.group(1)) / "lcm.log" if m else None
            if log is not None and log.exists() and log.stat().st_size > 2_000_000:  # ~1 s of sim
                break
        else:
            pytest.fail("the run never got going: " + err.read_text())
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = err.read_text()
    assert proc.returncode == 130, text
    r = json.loads(out.read_text())
    assert r["interrupted"] is True
    assert 0 < r["sim_time_s"] < 60
    data = report_mod.read_log(r["lcm_log"])  # readable to its end
    assert len(data.gt_t) > 100
    assert "Traceback" not in text
