"""The CI-sized part of `make faults` (services/scenario/fault_suite.py CI_CASES): the whole stack as
processes in lockstep with faults injected; the outcomes are judged from the ground truth."""

from __future__ import annotations

import pytest

from services.scenario import fault_suite


def _case(name):
    return next(c for c in fault_suite.CI_CASES if c.name == name)


@pytest.mark.slow
def test_lossy_links_and_corrupt_states_the_walk_completes(tmp_path):
    r = fault_suite.run_case(_case("ci_lossy_and_corrupt"), tmp_path)
    assert r.get("fell") is False, r.get("error")
    assert r["exit_code"] == 0
    assert r["steps_planned"] >= 4 and r["steps_completed"] == r["steps_planned"]
    applied = {a["spec"]: a["applied"] for a in r["link_faults_applied"]}
    assert applied["1.0:drop:ATLAS_STATE:2:2"] > 10 and applied["1.0:drop:ATLAS_COMMAND:2:2"] > 10
    assert applied["2.0:corrupt:ATLAS_STATE:5"] == 5
    c = r["rejected"]
    # each dropped state noticed and answered by the controller, not waited out by the sim
    assert c["controller.state_lost_events"] >= applied["1.0:drop:ATLAS_STATE:2:2"] // 2
    assert c["controller.commands_resent"] >= 1
    assert c.get("controller.rejected_bad_state", 0) + c.get("controller.rejected_undecodable_state", 0) >= 5
    assert r["sim_summary"]["lockstep_timeouts"] <= 2  # the watchdog answered, the sim did not time out


@pytest.mark.slow
def test_planner_restarted_mid_walk_the_walk_resumes(tmp_path):
    r = fault_suite.run_case(_case("ci_planner_restarted"), tmp_path)
    assert r.get("fell") is False, r.get("error")
    assert [e["action"] for e in r["fault_events"]] == ["kill", "restart"]
    assert r["rejected"].get("planner.resumed_from_checkpoint") == 1
    assert r["steps_planned"] == 5 and r["steps_completed"] == 5
    assert not r["plans_refused"] and not r["services_exited_early"]


@pytest.mark.slow
def test_planner_killed_mid_swing_the_step_completes_and_the_robot_stands(tmp_path):
    """Killed in the middle of footstep 1's swing: that step lands, the rest of the plan's 3-footstep
    horizon (footsteps 2 and 3) is not walked, and the COM comes to rest over the feet (ground truth)."""
    r = fault_suite.run_case(_case("ci_planner_killed"), tmp_path)
    assert r.get("fell") is False, r.get("error")
    assert [e["action"] for e in r["fault_events"]] == ["kill"]
    so = r["stop_outcome"]
    assert so["touchdowns_before_kill"] == 1 and so["touchdowns_after_kill"] == 1, so
    assert r["steps_planned"] == 4 and r["steps_completed"] == 2
    c = r["rejected"]
    assert c.get("controller.planner_dead") == 1 and not c.get("controller.stand_refused")
    assert so["rest_after_last_touchdown_s"] is not None and so["rest_after_last_touchdown_s"] < 2.5, so
    assert so["final_com_speed_mps"] < fault_suite.REST_SPEED_MPS
    assert so["com_margin_m"] > 0.03 and so["capture_point_margin_m"] > 0.03, so
