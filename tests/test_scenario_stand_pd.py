"""The first closed loop over LCM: sim + stand_pd as separate processes, lockstep (issue 2 s.5-6)."""

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_stand_pd_scenario_holds_the_pelvis(tmp_path):
    out = tmp_path / "r.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.scenario",
            "stand_pd",
            "--duration",
            "5",
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    r = json.loads(out.read_text())
    assert r["fell"] is False
    assert r["sim_time_s"] == pytest.approx(5.0, abs=0.01)
    assert r["pelvis_max_deviation_m"] < 0.02
    counters = r["sim_counters"]
    assert counters["lockstep_timeouts"] == 0
    assert counters["commands_applied"] >= 4900
    # every key of the docs/CONTRACTS.md report exists (null where the scenario cannot fill it)
    from services.scenario.report import REPORT_KEYS

    assert set(REPORT_KEYS) <= set(r)
    assert r["qp_tick_ms"] is None and r["ddp_solve_ms"] is None
