"""The planner service: FOOTSTEP_PLAN + robot state -> WALKING_PLAN (paper Section II, IV-A).

    python -m services.planner [--lcm-url URL] [--state ground_truth|estimated] [--lockstep]
                               [--touchdown-source auto|controller|schedule] [--mass KG]
                               [--com-height M] [--swing-clearance M]
                               [--swing-height-profile apex|chord] [--set [SECTION.]FIELD=VALUE ...]

* Config: PlannerConfig with the model's total mass; --mass, --com-height, --swing-clearance and
  --swing-height-profile set mass_kg, com_height_m, swing_clearance_m and swing_height_profile;
  `--set` any field (services/common/overrides.py), applied last.

* State: `--state ground_truth` reads ATLAS_GROUND_TRUTH (p_world_com, v_world_com, p_world_foot,
  quat_world_foot); `--state estimated` reads ATLAS_STATE and computes the COM and sole poses with
  pinocchio (`services.common.pin_model.load_model()`), never silently falling back.
* Replanning (IV-A): a plan for the next 3 footsteps is computed when a FOOTSTEP_PLAN arrives and
  again at every touchdown: the controller's (CONTROLLER_STATUS.touchdown_foot >= 0) or, when no
  controller runs, the plan's own schedule (the end of the swing). `auto` uses the controller's
  touchdowns once a CONTROLLER_STATUS has been seen, else the schedule.
* FOOTSTEP_PLAN.utime is the walk's start time: a plan whose utime lies ahead of the newest state is
  held and planned from the first state at or after it (deterministic in lockstep).
* The solve runs on a worker thread so message handling never blocks and the newest plan is always
  served; `--lockstep` solves synchronously inside the handler instead (deterministic: the lead's
  scenario runner uses it). All LCM calls stay on the main thread (one LCM object per thread).
* Bad input (too long / too high / out of order / NaN footsteps, bad timing): WALKING_PLAN with
  status 1 and status_reason, a log line, a counter; the node keeps running and the last good plan
  stays in force (the controller keeps it since status != 0).
* PLANNER_STATUS (service_status_t) after every plan and every 0.1 s of sim time.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np

from services.common import lcm_util
from services.common.overrides import merge, parse_sets
from services.common.status import (
    PLAN_INVALID_FOOTSTEPS,
    PLAN_OK,
    SERVICE_DEGRADED,
    SERVICE_ERROR,
    SERVICE_OK,
    SUPPORT_DOUBLE,
)
from services.common.walking_plan import WalkingPlan
from services.monitor.core import FieldPeeker, peek_utime
from services.planner.config import PlannerConfig
from services.planner.core import ComFeetState, FootstepError, FootstepPlan, Planner, validate_footsteps
from services.planner.session import PlanRequest, WalkSession

log = logging.getLogger("planner")

STATUS_PERIOD_US = 100_000  # PLANNER_STATUS period in sim time [us]
CONTROLLER_SEEN_US = 1_000_000  # auto touchdown source: a controller seen within this sim time [us]


def state_from_ground_truth(msg) -> ComFeetState:
    """ground_truth_t -> ComFeetState (COM, COM velocity and sole poses computed by the simulator)."""
    X = np.concatenate([np.asarray(msg.p_world_com, dtype=float), np.asarray(msg.v_world_com, dtype=float)])
    return ComFeetState(
        int(msg.utime),
        X,
        np.asarray(msg.p_world_foot, dtype=float).reshape(2, 3),
        np.asarray(msg.quat_world_foot, dtype=float).reshape(2, 4),
    )


class PinocchioStateAdapter:
    """robot_state_t (estimated) -> ComFeetState with pinocchio: COM and its velocity, and the sole
    frames l_sole / r_sole (services.common.pin_model)."""

    def __init__(self):
        import pinocchio as pin

        from services.common import pin_model

        self.pin = pin
        self.model = pin_model.load_model()
        self.data = self.model.createData()
        self.soles = pin_model.sole_frame_ids()

    def __call__(self, msg) -> ComFeetState:
        pin = self.pin
        q = np.asarray(msg.q, dtype=float)
        v = np.asarray(msg.v, dtype=float)
        if q.shape != (self.model.nq,) or v.shape != (self.model.nv,):
            raise ValueError(f"state: nq {q.shape} nv {v.shape}, expected {self.model.nq} {self.model.nv}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise ValueError("state: non-finite q or v")
        pin.centerOfMass(self.model, self.data, q, v)
        pin.updateFramePlacements(self.model, self.data)
        p = np.empty((2, 3))
        quat = np.empty((2, 4))
        for i, fid in enumerate(self.soles):
            M = self.data.oMf[fid]
            p[i] = M.translation
            quat[i] = pin.Quaternion(M.rotation).coeffs()  # x y z w
        X = np.concatenate([np.array(self.data.com[0]), np.array(self.data.vcom[0])])
        return ComFeetState(int(msg.utime), X, p, quat)


@dataclass
class NodeOptions:
    state_source: str = "ground_truth"  # "ground_truth" | "estimated"
    lockstep: bool = False  # solve synchronously in the handler (deterministic)
    touchdown_source: str = "auto"  # "auto" | "controller" | "schedule"
    checkpoint: str | None = None  # progress file: a restarted planner resumes the walk from it


class PlannerNode:
    """The LCM shell around `Planner` and its `WalkSession` (the walk protocol): decode, call, encode."""

    def __init__(
        self, lc, planner: Planner | None = None, options: NodeOptions | None = None, state_adapter=None
    ):
        self.lc = lc
        self.planner = planner or Planner()
        self.session = WalkSession(self.planner)
        self.opt = options or NodeOptions()
        if self.opt.state_source not in ("ground_truth", "estimated"):
            raise ValueError(f"--state {self.opt.state_source!r}: expected ground_truth or estimated")
        if self.opt.touchdown_source not in ("auto", "controller", "schedule"):
            raise ValueError(f"--touchdown-source {self.opt.touchdown_source!r}")
        self._adapter = state_adapter
        # The newest state arrives at 1 kHz but is used only at the walk's start and at touchdowns:
        # its bytes are kept and decoded (lcm decode + pinocchio for the estimated state) when read.
        self._state: ComFeetState | None = None  # newest decoded good state
        self._raw: tuple[bytes, bool] | None = None  # newest undecoded (bytes, is ground truth)
        self._raw_utime: int | None = None
        from atlas_lcm import controller_status_t

        self._peek_td_count = FieldPeeker(controller_status_t, "touchdown_count")
        self._peek_td_foot = FieldPeeker(controller_status_t, "touchdown_foot")
        self._peek_replan = FieldPeeker(controller_status_t, "replan_request")
        self.controller_seen_utime: int | None = None
        self.controller_touchdowns: int | None = None  # CONTROLLER_STATUS.touchdown_count last seen
        self.last_status_utime = -(10**18)
        self.status_message = ""
        self.last_solve_ms = 0.0
        self.counters = {
            "footstep_plans": 0,
            "plans_published": 0,
            "plans_refused": 0,
            "solver_failures": 0,
            "touchdowns": 0,
            "touchdowns_ignored": 0,
            "touchdowns_recovered": 0,
            "states": 0,
            "states_decoded": 0,
            "states_rejected": 0,
            "statuses_rejected": 0,
            "replans_dropped": 0,
            "swing_replans": 0,
            "recovery_steps": 0,
            "resumed_from_checkpoint": 0,
        }
        self._fplan_bytes: dict[int, bytes] = {}  # FOOTSTEP_PLAN bytes by plan_id (for the checkpoint)
        self._resume = load_checkpoint(self.opt.checkpoint) if self.opt.checkpoint else None
        if self._resume is not None:
            log.info("checkpoint %s: resuming footstep plan %d from footstep %d once the robot stands",
                     self.opt.checkpoint, self._resume["fplan"].plan_id, self._resume["next_step"])
        from atlas_lcm import controller_status_t as _cs

        self._peek_support = FieldPeeker(_cs, "support")
        self._peek_qp_status = FieldPeeker(_cs, "qp_status")
        self.controller_support: int | None = None
        self._lock = threading.Lock()
        self._results: queue.Queue[WalkingPlan] = queue.Queue()
        self._slot: PlanRequest | None = None
        self._wake = threading.Condition(self._lock)
        self._stop = False
        self._worker: threading.Thread | None = None
        if self.opt.state_source == "ground_truth":
            lc.subscribe(lcm_util.GROUND_TRUTH, self._on_ground_truth)
        else:
            lc.subscribe(lcm_util.STATE, self._on_state)
        lc.subscribe(lcm_util.FOOTSTEP_PLAN, self._on_footstep_plan)
        lc.subscribe(lcm_util.CONTROLLER_STATUS, self._on_controller_status)
        if not self.opt.lockstep:
            self._worker = threading.Thread(target=self._work, name="planner-ddp", daemon=True)
            self._worker.start()

    # ---------------------------------------------------------------- handlers
    def _on_ground_truth(self, channel, data):
        self._on_raw_state(data, True)

    def _on_state(self, channel, data):
        self._on_raw_state(data, False)

    def _on_raw_state(self, data: bytes, ground_truth: bool) -> None:
        """Keep the bytes of the newest state (type and utime checked now, the rest when it is read)."""
        from atlas_lcm import ground_truth_t, robot_state_t

        t = ground_truth_t if ground_truth else robot_state_t
        if data[:8] != t._get_packed_fingerprint() or len(data) < 16:
            self._reject_state(f"{t.__name__}: wrong type or truncated ({len(data)} bytes)")
            return
        self._raw, self._raw_utime = (data, ground_truth), peek_utime(data)
        self._new_state(self._raw_utime)

    @property
    def state(self) -> ComFeetState | None:
        """The newest good state (decoded on first read; a bad one is rejected and the previous kept)."""
        if self._raw is not None:
            (data, gt), self._raw = self._raw, None
            try:
                if gt:
                    from atlas_lcm import ground_truth_t

                    st = state_from_ground_truth(ground_truth_t.decode(data))
                else:
                    from atlas_lcm import robot_state_t

                    if self._adapter is None:
                        self._adapter = PinocchioStateAdapter()
                    st = self._adapter(robot_state_t.decode(data))
            except Exception as e:  # malformed message
                self._reject_state(f"{'ground truth' if gt else 'estimated state'}: {e}")
                return self._state
            if not (np.all(np.isfinite(st.X)) and np.all(np.isfinite(st.p_world_foot))):
                self._reject_state(f"non-finite COM or foot at utime {st.utime}")
                return self._state
            self._state = st
            self.counters["states_decoded"] += 1
        return self._state

    @state.setter
    def state(self, st: ComFeetState | None) -> None:
        self._state, self._raw = st, None
        self._raw_utime = None if st is None else st.utime

    def _reject_state(self, why: str) -> None:
        self.counters["states_rejected"] += 1
        if self.counters["states_rejected"] <= 5:
            log.warning("rejected state: %s", why)
        self.status_message = why

    def _new_state(self, utime: int) -> None:
        self.counters["states"] += 1
        if self._resume is not None:
            self._try_resume(utime)
        if self.session.start_due(utime):
            self._request(self.session.start(self.session.pending, self.state))
        elif self._use_schedule_touchdowns():
            self._schedule_touchdown(utime)
        if utime - self.last_status_utime >= STATUS_PERIOD_US:
            self._publish_status(utime)
        self.poll()

    def _on_footstep_plan(self, channel, data):
        from atlas_lcm import footstep_plan_t

        self.counters["footstep_plans"] += 1
        try:
            msg = footstep_plan_t.decode(data)
            fplan = FootstepPlan.from_lcm(msg)
        except Exception as e:
            self._refuse(None, f"FOOTSTEP_PLAN does not decode: {e}")
            return
        self._fplan_bytes[fplan.plan_id] = bytes(data)
        fplan = self.planner.prepare(fplan)  # its gait: heel strike, double support, planner settings
        log.info("FOOTSTEP_PLAN %d: %d footsteps, gait %s", fplan.plan_id, len(fplan.steps),
                 fplan.gait.describe())
        session = self.session
        last_id = session.last_plan_id
        if last_id is not None and fplan.plan_id < last_id:
            self._refuse(fplan, f"out of order: plan_id {fplan.plan_id} < last accepted {last_id}")
            return
        if last_id is not None and fplan.plan_id == last_id:
            log.info("FOOTSTEP_PLAN %d repeated: ignored", fplan.plan_id)
            return
        state = self.state
        if state is None or fplan.utime > state.utime:
            # planned at the first state at or after the plan's utime (its start time): in lockstep
            # the controller waits at that tick for this plan, so the answer is deterministic
            session.pending = fplan
            return
        if session.walking(state.utime):
            # applied at the next touchdown; checked now against the feet as they will be then
            try:
                feet = session.feet_after_current_step(state.utime)
                validate_footsteps(fplan, 0, feet, self.planner.config_for(fplan))
            except FootstepError as e:
                self._refuse(fplan, str(e))
                return
            session.last_plan_id = fplan.plan_id
            session.pending = fplan
            return
        self._request(session.start(fplan, state))

    def _on_controller_status(self, channel, data):
        try:  # three fields of a 1 kHz message: read in place, no full decode
            utime, count, foot = peek_utime(data), self._peek_td_count(data), self._peek_td_foot(data)
        except ValueError as e:
            self.counters["statuses_rejected"] += 1
            self.status_message = f"CONTROLLER_STATUS: {e}"
            return
        self.controller_seen_utime = int(utime)
        try:
            bad_state = self._peek_qp_status(data) == 1
        except ValueError:
            bad_state = True
        if bad_state:
            # the answer to a state the controller refused: its touchdown fields are not the walk's
            # (a fresh status), so they must not look like a touchdown count going back and forth
            self.counters["statuses_rejected"] += 1
            return
        if self._resume is not None:
            try:
                self.controller_support = self._peek_support(data)
            except ValueError:
                pass
        last = self.controller_touchdowns
        self.controller_touchdowns = count
        if self.opt.touchdown_source == "schedule":
            return
        if foot >= 0:
            self._touchdown(int(foot))
        elif self._peek_replan(data):
            self._swing_replan()
        elif last is not None and count == last + 1 and self.session.fplan is not None \
                and self.session.next_step < len(self.session.fplan.steps):
            # The status of the touchdown tick itself was lost (a dropped datagram): the count says a
            # foot landed; it is the one the footsteps expect. Without this the lockstep controller
            # waits out its plan timeout and the run is no longer reproducible.
            self.counters["touchdowns_recovered"] += 1
            log.warning("touchdown %d seen only in touchdown_count: status message lost", count)
            self._touchdown(self.session.fplan.steps[self.session.next_step].foot)

    # ---------------------------------------------------------------- checkpoint (restart)
    def _save_checkpoint(self) -> None:
        """The walk's progress (footsteps, the next one, the controller's touchdown count then, and when
        the plan in force ends) into the checkpoint file, so that a restarted planner can resume."""
        s = self.session
        if not self.opt.checkpoint or s.fplan is None or s.fplan.plan_id not in self._fplan_bytes:
            return
        plan = s.last_good
        end = None if plan is None or not plan.phases else plan.t0_utime + int(plan.phases[-1].t_end_s * 1e6)
        save_checkpoint(self.opt.checkpoint, self._fplan_bytes[s.fplan.plan_id], s.next_step,
                        self.controller_touchdowns or 0, end)

    def _try_resume(self, utime: int) -> None:
        """Resume the checkpoint's walk once the controller reports both feet down after the old
        plan's end; the footsteps taken since the checkpoint come from its touchdown count."""
        r = self._resume
        if self.controller_touchdowns is None or self.controller_support != SUPPORT_DOUBLE:
            return
        if r["plan_end_utime"] is not None and utime < r["plan_end_utime"]:
            return
        state = self.state
        if state is None:
            return
        self._resume = None
        n = r["next_step"] + max(0, self.controller_touchdowns - r["controller_touchdowns"])
        fplan = r["fplan"]
        if n >= len(fplan.steps):
            log.info("checkpoint: all %d footsteps were taken; nothing to resume", len(fplan.steps))
            return
        self.counters["resumed_from_checkpoint"] += 1
        log.info("resuming footstep plan %d from footstep %d of %d", fplan.plan_id, n, len(fplan.steps))
        self._fplan_bytes[fplan.plan_id] = r["bytes"]
        self._request(self.session.resume(fplan, n, state))

    # ---------------------------------------------------------------- walking logic
    def _use_schedule_touchdowns(self) -> bool:
        if self.opt.touchdown_source == "schedule":
            return True
        if self.opt.touchdown_source == "controller":
            return False
        return (
            self.controller_seen_utime is None
            or self._raw_utime is None
            or self._raw_utime - self.controller_seen_utime > CONTROLLER_SEEN_US
        )

    def _schedule_touchdown(self, utime: int) -> None:
        """Without a controller, the plan's schedule says when the swing foot lands."""
        s = self.session
        plan = s.last_good
        if plan is None or s.fplan is None or s.next_step >= len(s.fplan.steps):
            return
        ends = [p.t_end_s for p in plan.phases if p.swing_foot >= 0 and p.step_index == s.next_step]
        if ends and plan.rel_time(utime) >= max(ends) - 1e-9:
            self._touchdown(s.fplan.steps[s.next_step].foot)

    def _touchdown(self, foot: int) -> None:
        if self.session.fplan is None or self.state is None:
            return
        taken, req = self.session.touchdown(foot, self.state)
        if not taken:
            self.counters["touchdowns_ignored"] += 1
            return
        self.counters["touchdowns"] += 1
        self._save_checkpoint()
        if req is not None:
            self._request(req)

    def _swing_replan(self) -> None:
        """The controller's replan request: walking (the COM left its plan's tube), a plan from this
        state in single support; standing (its capture point left the feet), a recovery step; or a
        refusal with the reason (each ends the lockstep controller's wait)."""
        if self.state is None:
            return
        s = self.session
        walking = s.walking(self.state.utime)
        req = s.swing_request(self.state) if walking else s.recovery_request(self.state)
        if isinstance(req, str):
            self._refuse(s.fplan, f"{'replan in single support' if walking else 'recovery step'}: {req}")
            return
        self.counters["swing_replans" if walking else "recovery_steps"] += 1
        self._request(req)

    # ---------------------------------------------------------------- solving
    def _request(self, req: PlanRequest) -> None:
        """Solve `req`: in the handler (lockstep) or on the worker thread (the newest request wins)."""
        if self.opt.lockstep:
            self._accept(self.session.solve(req))
            return
        with self._wake:
            if self._slot is not None:
                self.counters["replans_dropped"] += 1
            self._slot = req
            self._wake.notify()

    def _work(self) -> None:
        while True:
            with self._wake:
                while self._slot is None and not self._stop:
                    self._wake.wait()
                if self._stop:
                    return
                req, self._slot = self._slot, None
            try:
                plan = self.session.solve(req)
            except Exception as e:  # never let the worker die
                log.exception("planner crashed")
                plan = self.planner.refuse(
                    req.fplan, req.state.utime, f"planner exception: {e}", 2, req.replan_index
                )
                plan._request = req
            self._results.put(plan)

    def poll(self) -> None:
        """Publish the plans the worker has finished (main thread)."""
        while True:
            try:
                plan = self._results.get_nowait()
            except queue.Empty:
                return
            self._accept(plan)

    def _accept(self, plan: WalkingPlan) -> None:
        if self.session.accept(plan):
            self.status_message = plan.status_reason
            self._save_checkpoint()
        else:
            key = "plans_refused" if plan.status == PLAN_INVALID_FOOTSTEPS else "solver_failures"
            self.counters[key] += 1
            self.status_message = plan.status_reason
            log.warning("plan %d refused (status %d): %s", plan.plan_id, plan.status, plan.status_reason)
        self.last_solve_ms = plan.solve_ms
        self._publish_plan(plan)
        req = getattr(plan, "_request", None)
        if plan.status == PLAN_OK and req is not None and req.recovery:
            # the recovery footsteps on FOOTSTEP_PLAN too, for the log, lcm-spy and the viewer (after
            # the plan: the controller then walks and takes no footstep plan for a start)
            data = req.fplan.to_lcm().encode()
            self._fplan_bytes[req.fplan.plan_id] = data
            self.lc.publish(lcm_util.FOOTSTEP_PLAN, data)

    def _refuse(self, fplan: FootstepPlan | None, reason: str) -> None:
        utime = self._raw_utime if self._raw_utime is not None else 0
        plan = self.planner.refuse(fplan, utime, reason, PLAN_INVALID_FOOTSTEPS, self.session.next_index())
        self._accept(plan)

    # ---------------------------------------------------------------- publishing
    def _publish_plan(self, plan: WalkingPlan) -> None:
        self.lc.publish(lcm_util.WALKING_PLAN, plan.encode())
        self.counters["plans_published"] += 1
        self._publish_status(plan.utime)

    def _publish_status(self, utime: int) -> None:
        from services.common.lcm_util import status_msg

        level = SERVICE_OK if not self.status_message else (
            SERVICE_DEGRADED if self.session.last_good is not None else SERVICE_ERROR)
        if self.counters["plans_refused"] == 0 and self.counters["solver_failures"] == 0:
            level = SERVICE_OK
        msg = status_msg(
            "planner", utime, level, self.status_message, self.last_solve_ms * 1e3, self.counters
        )
        self.lc.publish(lcm_util.PLANNER_STATUS, msg.encode())
        self.last_status_utime = utime

    def close(self) -> None:
        with self._wake:
            self._stop = True
            self._wake.notify()
        if self._worker is not None:
            self._worker.join(timeout=1.0)

    def spin(self, duration_s: float | None = None) -> None:
        t_end = None if duration_s is None else time.monotonic() + duration_s
        while t_end is None or time.monotonic() < t_end:
            self.lc.handle_timeout(5)
            self.poll()


def save_checkpoint(path: str, fplan_bytes: bytes, next_step: int, controller_touchdowns: int,
                    plan_end_utime: int | None) -> None:
    import json
    import os

    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump({"footstep_plan": fplan_bytes.hex(), "next_step": next_step,
                   "controller_touchdowns": controller_touchdowns, "plan_end_utime": plan_end_utime}, f)
    os.replace(tmp, path)  # a kill mid-write leaves the previous checkpoint


def load_checkpoint(path: str) -> dict | None:
    """The checkpoint's contents (None when there is none yet; a damaged one is logged and ignored)."""
    import json
    from pathlib import Path

    if not Path(path).exists():
        return None
    try:
        from atlas_lcm import footstep_plan_t

        d = json.loads(Path(path).read_text())
        raw = bytes.fromhex(d["footstep_plan"])
        return {"fplan": FootstepPlan.from_lcm(footstep_plan_t.decode(raw)), "bytes": raw,
                "next_step": int(d["next_step"]), "controller_touchdowns": int(d["controller_touchdowns"]),
                "plan_end_utime": d.get("plan_end_utime")}
    except Exception as e:  # noqa: BLE001 - a bad checkpoint must not stop the planner
        log.warning("checkpoint %s ignored: %s", path, e)
        return None


def nominal_com_height() -> float:
    """COM height above the mean sole height in the model's nominal stance [m] (pinocchio)."""
    from atlas_lcm import robot_state_t

    from services.common import atlas_model as am

    msg = robot_state_t()
    msg.q = am.nominal_configuration().tolist()
    msg.v = [0.0] * (len(msg.q) - 1)
    st = PinocchioStateAdapter()(msg)
    return float(st.X[2] - st.p_world_foot[:, 2].mean())


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m services.planner",
                                 description="DDP COM planner service (paper Section II)")
    ap.add_argument("--lcm-url", default=None)
    ap.add_argument("--state", choices=("ground_truth", "estimated"), default="ground_truth")
    ap.add_argument("--lockstep", action="store_true", help="solve synchronously (deterministic)")
    ap.add_argument("--touchdown-source", choices=("auto", "controller", "schedule"), default="auto")
    ap.add_argument("--mass", type=float, default=None, help="point mass [kg] (default: the model's total)")
    ap.add_argument(
        "--com-height",
        type=float,
        default=None,
        help="walking COM height above the stance sole [m] (default: PlannerConfig.com_height_m)",
    )
    ap.add_argument(
        "--swing-clearance",
        type=float,
        default=None,
        help="swing apex above the higher foothold [m] (default: PlannerConfig.swing_clearance_m)",
    )
    ap.add_argument(
        "--swing-height-profile",
        choices=("apex", "chord"),
        default=None,
        help="swing-foot height: apex above the higher foothold, or along the chord between the"
        " footholds plus a bump (ramps) (default: PlannerConfig.swing_height_profile)",
    )
    ap.add_argument("--set", action="append", default=[], metavar="[SECTION.]FIELD=VALUE",
                    help="override a PlannerConfig field, VALUE as JSON, e.g. --set horizon_steps=5 or "
                         "--set weights.r_cop=2000 (repeatable, applied after the options above; "
                         "services/common/overrides.py)")
    ap.add_argument("--duration", type=float, default=None, help="stop after this wall time [s]")
    ap.add_argument("--checkpoint", default=os.environ.get("ATLAS_PLANNER_CHECKPOINT"), metavar="PATH",
                    help="keep the walk's progress here; started again, resume from it (default "
                         "$ATLAS_PLANNER_CHECKPOINT)")
    ap.add_argument("--batch-ms", type=float, default=2.0,
                    help="udpm: read the inputs every this many ms (one wake-up per batch instead of one "
                         "per message; 0: per message)")
    ap.add_argument("--log-level", default="INFO")
    return ap


def config_from_args(ap: argparse.ArgumentParser, args: argparse.Namespace) -> PlannerConfig:
    """PlannerConfig: the model's total mass, then --mass / --com-height / --swing-clearance /
    --swing-height-profile (aliases of mass_kg, com_height_m, swing_clearance_m,
    swing_height_profile), then the --set items (a bad name or value: ap.error naming it)."""
    aliases = {"mass_kg": args.mass, "com_height_m": args.com_height,
               "swing_clearance_m": args.swing_clearance, "swing_height_profile": args.swing_height_profile}
    kw = {k: v for k, v in aliases.items() if v is not None}
    if args.mass is None:
        try:
            from services.common.atlas_model import total_mass

            kw["mass_kg"] = total_mass()
        except Exception:
            pass
    try:
        return merge(PlannerConfig(**kw), parse_sets(args.set))
    except ValueError as e:  # ConfigError, or PlannerConfig's own checks
        ap.error(str(e))


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    from services.common.lcm_util import make_lcm, resolve_url, setup_logging

    setup_logging("planner", args.log_level)
    config = config_from_args(ap, args)
    lc = make_lcm(args.lcm_url)
    batched = args.batch_ms > 0 and resolve_url(args.lcm_url).startswith("udpm://")
    if batched:  # the 1 kHz state and controller status: 2000 wake-ups a second otherwise
        from services.common.lcm_rx import BatchedLcm

        lc = BatchedLcm(lc, args.lcm_url, args.batch_ms)
    node = PlannerNode(
        lc,
        Planner(config),
        NodeOptions(args.state, args.lockstep, args.touchdown_source, args.checkpoint),
    )
    state_ch = lcm_util.GROUND_TRUTH if args.state == "ground_truth" else lcm_util.STATE
    channels = [state_ch, lcm_util.FOOTSTEP_PLAN, lcm_util.CONTROLLER_STATUS]
    if batched:
        log.info("inputs %s read every %g ms (kernel channel filter)", ", ".join(channels), args.batch_ms)
    else:
        lcm_util.receive_only(node.lc, args.lcm_url, channels, log)
    log.info(
        "planner up: state %s, %s, touchdowns %s, m %.1f kg, COM height %.3f m",
        args.state,
        "lockstep" if args.lockstep else "worker thread",
        args.touchdown_source,
        node.planner.config.mass_kg,
        node.planner.config.com_height_m,
    )
    try:
        node.spin(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
