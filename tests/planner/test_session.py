"""The walk session (services/planner/session.py): start at the plan's utime, replan at the expected
footstep's touchdowns only, adopt solved plans only."""

from __future__ import annotations

from dataclasses import replace

from services.planner.core import Planner
from services.planner.demo import straight_walk
from services.planner.session import WalkSession


def test_start_touchdowns_and_the_last_step():
    fplan, state = straight_walk(2, 0.3)
    fplan = replace(fplan, utime=state.utime + 1000)
    s = WalkSession(Planner())
    s.pending = fplan
    assert not s.start_due(state.utime)
    st = replace(state, utime=fplan.utime)
    assert s.start_due(st.utime)
    req = s.start(s.pending, st)
    # the footsteps with the gait the planner's rules give them (level 0.3 m steps: its own settings)
    assert req.fplan.steps == fplan.steps and req.fplan.gait.classes == ()
    assert (req.next_step, req.from_standing, req.previous, req.replan_index) == (0, True, None, 1)
    assert s.pending is None and s.fplan is None  # adopted only once its plan solves
    first = s.solve(req)
    assert s.accept(first) and s.fplan is req.fplan and s.last_good is first and s.walking(st.utime)
    assert not s.start_due(st.utime)
    wrong = 1 - fplan.steps[0].foot
    assert s.touchdown(wrong, st) == (False, None) and s.next_step == 0
    taken, req = s.touchdown(fplan.steps[0].foot, st)
    assert taken and (req.next_step, req.from_standing, req.previous) == (1, False, first)
    assert req.replan_index == 2
    assert s.accept(s.solve(req)) and s.next_step == 1
    taken, req = s.touchdown(fplan.steps[1].foot, st)  # the last footstep
    assert taken and s.next_step == 2 and req is not None  # the final double support's plan
    assert s.touchdown(fplan.steps[1].foot, st) == (False, None)  # no footstep left


def test_a_refused_plan_changes_nothing():
    fplan, state = straight_walk(2, 0.3)
    s = WalkSession(Planner())
    req = s.start(fplan, state)
    plan = s.solve(req)
    assert s.accept(plan)
    bad = s.planner.refuse(fplan, state.utime, "test", 1, s.next_index())
    assert not s.accept(bad) and s.last_good is plan and s.fplan is req.fplan
