"""The walk session: when a walk is planned and replanned (docs/CONTRACTS.md, "Walking in lockstep").

The protocol, shared by the planner node (services/planner/node.py) and the in-process harness
(services/scenario/inproc.py):

* A footstep plan waits (`pending`) until its start: FOOTSTEP_PLAN.utime is the walk's start time,
  and the first plan is computed from the first state at or after it, from standing (the long
  weight-shift double support), once no earlier plan is still being walked (`start_due`).
* Every touchdown of the foot the footsteps expect next (the controller's CONTROLLER_STATUS
  touchdown_foot, or the plan's schedule without a controller) advances `next_step` and is replanned
  from the state of that tick: the footsteps from `next_step` on, warm-started from the plan in
  force. A touchdown of the other foot, or after the last footstep, is ignored. A footstep plan that
  arrived while walking starts at the next touchdown instead.
* In lockstep the controller waits at the start tick and after each touchdown for the plan computed
  from that tick, so every plan depends only on the states, never on the machine's speed.
* A plan is adopted only when it solved (status PLAN_OK); a refused one leaves the footsteps and the
  plan in force unchanged.

The session only keeps this bookkeeping: its callers turn states and touchdowns into `PlanRequest`s
through it, solve them (`solve`, in the caller's thread or a worker) and hand the plans back
(`accept`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.common.status import PLAN_OK
from services.common.walking_plan import WalkingPlan
from services.planner.core import ComFeetState, FootstepError, FootstepPlan, Planner


@dataclass
class PlanRequest:
    """The arguments of one Planner.plan call."""

    fplan: FootstepPlan
    next_step: int
    state: ComFeetState
    from_standing: bool
    previous: WalkingPlan | None
    replan_index: int
    in_swing: bool = False  # a replan in single support, the COM out of its tube (Planner.replan_in_swing)
    recovery: bool = False  # the footsteps are the planner's own recovery step (Planner.recovery_footsteps)


class WalkSession:
    """The walk in progress: its footsteps, the next one to take, the plan in force. Every
    touchdown of the walk, the last one too, gets a replan (the lockstep controller waits for one)."""

    def __init__(self, planner: Planner):
        self.planner = planner
        self.fplan: FootstepPlan | None = None  # footsteps being walked
        self.pending: FootstepPlan | None = None  # a plan waiting for its start / the next touchdown
        self.next_step = 0  # index of the next footstep to take
        self.last_good: WalkingPlan | None = None  # the plan in force
        self.last_plan_id: int | None = None  # the newest footstep plan adopted or queued
        self.replan_index = 0

    def next_index(self) -> int:
        """The replan index of the next plan (or refusal) computed."""
        self.replan_index += 1
        return self.replan_index

    def walking(self, utime: int) -> bool:
        """A plan is in force and not yet finished at `utime`."""
        plan = self.last_good
        return plan is not None and not plan.is_finished(plan.rel_time(utime))

    def start_due(self, utime: int) -> bool:
        """The pending footstep plan starts at this state (its start time reached, no walk going on)."""
        return self.pending is not None and utime >= self.pending.utime and not self.walking(utime)

    def start(self, fplan: FootstepPlan, state: ComFeetState, from_standing: bool = True) -> PlanRequest:
        """Adopt `fplan` (it becomes the walk once its first plan solves) and plan it from `state`."""
        self.pending = None
        fplan = self.planner.prepare(fplan)
        self.last_plan_id = fplan.plan_id
        return PlanRequest(fplan, 0, state, from_standing, self.last_good, self.next_index())

    def resume(self, fplan: FootstepPlan, next_step: int, state: ComFeetState) -> PlanRequest:
        """Plan `fplan` from footstep `next_step`, from standing (a restarted planner's checkpoint)."""
        fplan = self.planner.prepare(fplan)
        self.last_plan_id = fplan.plan_id
        return PlanRequest(fplan, next_step, state, True, None, self.next_index())

    def touchdown(self, foot: int, state: ComFeetState) -> tuple[bool, PlanRequest | None]:
        """A touchdown of `foot` at `state`: (whether it was the expected footstep's, the replan it
        asks for or None)."""
        fplan = self.fplan
        if fplan is None or self.next_step >= len(fplan.steps) or fplan.steps[self.next_step].foot != foot:
            return False, None
        self.next_step += 1
        if self.pending is not None:
            return True, self.start(self.pending, state, from_standing=False)
        return True, PlanRequest(fplan, self.next_step, state, False, self.last_good, self.next_index())

    def swing_request(self, state: ComFeetState) -> PlanRequest | str:
        """The replan in single support the controller asked for at `state` (CONTROLLER_STATUS
        replan_request: the COM left its plan's tube, walking_plan.TubeSettings), or why there is none
        (the caller publishes that as a refusal, which ends the controller's wait)."""
        if self.last_good is None or self.fplan is None:
            return "no walk in progress"
        if self.pending is not None:
            return "a new footstep plan is waiting for the next touchdown"
        return PlanRequest(self.fplan, self.next_step, state, False, self.last_good, self.next_index(),
                           in_swing=True)

    def recovery_request(self, state: ComFeetState) -> PlanRequest | str:
        """The recovery step the standing controller asked for at `state` (its capture point left the
        feet's support polygon): two footsteps (Planner.recovery_footsteps) planned from this state
        with the short double support, or why there is none."""
        if self.walking(state.utime):
            return "a walk is in progress"
        if self.pending is not None:
            return "a footstep plan is waiting for its start"
        try:
            fplan = self.planner.recovery_footsteps(state, (self.last_plan_id or 0) + 1)
        except FootstepError as e:
            return f"no recovery step: {e}"
        self.last_plan_id = fplan.plan_id
        self.next_step = 0
        return PlanRequest(fplan, 0, state, False, None, self.next_index(), recovery=True)

    def feet_after_current_step(self, utime: int) -> np.ndarray:
        """Sole positions (2, 3) [m] at the next touchdown of the plan in force, where a footstep plan
        that arrives now starts: the end of the swing in progress, or of the next one in a double
        support; the plan's last feet when no swing is left."""
        plan = self.last_good
        nxt = plan.next_touchdown(plan.rel_time(utime))
        return plan.phases[-1].p_world_foot_end if nxt is None else nxt[0]

    def solve(self, req: PlanRequest) -> WalkingPlan:
        """The plan `req` asks for (the request rides along on it, not serialised); touches no session
        state, so it may run on a worker thread."""
        if req.in_swing:
            res = self.planner.replan_in_swing(req.previous, req.state, req.replan_index)
            plan = res.plan if res is not None else self.planner.refuse(
                req.fplan, req.state.utime, "no single support to replan in", replan_index=req.replan_index)
        else:
            plan = self.planner.plan(req.fplan, req.next_step, req.state, req.from_standing, req.previous,
                                     req.replan_index).plan
        plan._request = req
        return plan

    def accept(self, plan: WalkingPlan) -> bool:
        """Adopt a solved plan (and its footsteps, if new); False for a refused one (nothing changes)."""
        if plan.status != PLAN_OK:
            return False
        req = getattr(plan, "_request", None)
        if req is not None and req.fplan is not self.fplan:
            self.fplan = req.fplan
            self.next_step = req.next_step
        moved = getattr(plan, "_footsteps", None)  # footsteps moved by the step adjustment
        if moved is not None and self.fplan is not None and moved.plan_id == self.fplan.plan_id:
            self.fplan = moved
        self.last_good = plan
        return True
