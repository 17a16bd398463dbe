"""LCM shell of the QP controller: state in, ATLAS_COMMAND + CONTROLLER_STATUS out (paper III, IV).

    python -m services.controller [--lcm-url URL] [--state ground_truth|estimated] [--config PATH]
                                  [--solver NAME] [--form reduced|full] [--mode balance|walk]
                                  [--sway-lateral-m M] [--sway-vertical-m M] [--sway-hz HZ]
                                  [--one-foot left|right] [--lift-height-m M] [--shift-s S]

--state ground_truth subscribes ATLAS_GROUND_TRUTH and uses its .state; --state estimated subscribes
ATLAS_STATE. There is no fallback from one to the other. Every state message is answered exactly
once with a command whose sensor_tick is the state's tick (lockstep): a state that fails to decode
or validate is answered with the held last safe command and an error status.
--mode walk follows the newest WALKING_PLAN with status 0 (standing balance until the first one);
--mode balance tracks the balance target given by the options.

--lockstep-plan (docs/CONTRACTS.md, "Walking in lockstep"): CONTROLLER_STATUS is published before
ATLAS_COMMAND, and after answering the walk's start tick (the first state at or after
FOOTSTEP_PLAN.utime) and every touchdown tick, the next state is held (not answered) until the
WALKING_PLAN computed from that tick (plan.utime == that state's utime) arrives, at most
--plan-wait-s of wall time (counted as plan_wait_timeout). A touchdown's wait that times out with no
WALKING_PLAN at all means the planner is dead: the controller stands (plan_reference.StandFallback,
docs/FAULTS.md); in real time, no WALKING_PLAN after a touchdown by the next lift-off of the plan in
force. A wait that saw only a rejected plan goes on with the plan in force.
"""

from __future__ import annotations

import argparse
import logging
import struct
import time

import numpy as np

from services.common import lcm_util
from services.common.overrides import ConfigError, deep_update, parse_sets
from services.common.state import RobotState
from services.common.status import PLAN_OK, QP_BAD_STATE
from services.controller import watchdog as watchdog_mod
from services.controller.config import ControllerConfig, load_config, resolve_predict_ticks
from services.controller.core import Command, Controller, Status
from services.controller.plan_reference import StandFallback
from services.controller.qp import SOLVERS
from services.controller.references import BalanceTarget

log = logging.getLogger("controller")
SENSOR_DRAIN_S = 0.001  # no state for this long: the idle check reads the watchdog's sensors [s]
PLAN_STATE_SLACK_US = 50_000  # a replan from a state this much older than the awaited tick still counts


def command_msg(cmd: Command, source: str = "controller"):
    """The reference encoding (lcm-gen) of a command; the node publishes encode_command's bytes."""
    return lcm_util.joint_command_msg(cmd.utime, cmd.sensor_tick, cmd.tau, cmd.kp, cmd.kd, cmd.q_d, cmd.v_d,
                                      source)


def status_msg(st: Status):
    from atlas_lcm import controller_status_t

    m = controller_status_t()
    m.utime = int(st.utime)
    m.sensor_tick = int(st.sensor_tick)
    m.mode = int(st.mode)
    m.support = int(min(st.support, 2))
    m.contact = [bool(c) for c in st.contact]
    m.touchdown_count = int(st.touchdown_count)
    m.touchdown_foot = int(st.touchdown_foot)
    m.replan_request = bool(st.replan_request)
    m.plan_replan_index = int(st.plan_replan_index)
    m.qp_status = int(st.qp_status)
    m.qp_status_text = st.qp_status_text
    m.solver = st.solver
    m.tick_us = float(st.tick_us)
    m.model_us = float(st.model_us)
    m.assembly_us = float(st.assembly_us)
    m.solve_us = float(st.solve_us)
    m.fallback_count = int(st.fallback_count)
    m.rejected_state_count = int(st.rejected_state_count)
    m.stale_state_count = int(st.stale_state_count)
    m.p_world_com_desired = [float(x) for x in st.p_world_com_desired]
    m.p_world_com_measured = [float(x) for x in st.p_world_com_measured]
    m.a_world_com_desired = [float(x) for x in st.a_world_com_desired]
    m.p_world_swing_desired = [float(x) for x in st.p_world_swing_desired]
    m.disturbance_wrench = [float(x) for x in st.disturbance_wrench]
    return m


def raw_state(msg) -> RobotState:
    """robot_state_t -> RobotState without validation (the core validates and holds on bad input)."""
    return RobotState(utime=int(msg.utime), tick=int(msg.tick), q=np.asarray(msg.q, dtype=float),
                      v=np.asarray(msg.v, dtype=float), contact=np.asarray(msg.contact, dtype=bool),
                      force_z=np.asarray(msg.force_z_foot, dtype=float), source=msg.source)


# ---- 1 kHz codecs: the same bytes / values as the lcm-gen classes, without their per-field Python work.
# They follow lcmtypes/robot_state_t, ground_truth_t, joint_command_t and controller_status_t field for
# field (tests/controller/test_node.py compares them with the generated encode / decode).
_FP: dict = {}


def _fingerprint(name: str) -> bytes:
    if name not in _FP:
        import atlas_lcm

        _FP[name] = getattr(atlas_lcm, name)._get_packed_fingerprint()
    return _FP[name]


def decode_state(data: bytes, ground_truth: bool) -> RobotState:
    """robot_state_t (or the .state of a ground_truth_t) -> RobotState, like raw_state(decode(data)),
    with q and v read in one np.frombuffer. Raises ValueError / struct.error on a malformed message."""
    if ground_truth:
        if data[:8] != _fingerprint("ground_truth_t"):
            raise ValueError("Decode error: not a ground_truth_t")
        off = 24  # fingerprint, utime, tick; the nested robot_state_t carries no fingerprint
    else:
        if data[:8] != _fingerprint("robot_state_t"):
            raise ValueError("Decode error: not a robot_state_t")
        off = 8
    utime, tick, nq, nv = struct.unpack_from(">qqii", data, off)
    if nq < 0 or nv < 0:
        raise ValueError(f"Decode error: nq {nq}, nv {nv}")
    off += 24
    qv = np.frombuffer(data, ">f8", nq + nv, off).astype(np.float64)
    off += 8 * (nq + nv)
    c0, c1, fz0, fz1, n_src = struct.unpack_from(">2b2dI", data, off)
    off += 22
    source = data[off : off + n_src][:-1].decode("utf-8", "replace")
    return RobotState(utime=utime, tick=tick, q=qv[:nq], v=qv[nq:], contact=np.array([c0 != 0, c1 != 0]),
                      force_z=np.array([fz0, fz1]), source=source)


def _string(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack(">I", len(b) + 1) + b + b"\0"


def encode_command(cmd: Command, source: str = "controller") -> bytes:
    """command_msg(cmd, source).encode(): the five joint arrays packed big-endian in one numpy call."""
    n = len(cmd.tau)
    arrays = (cmd.tau, cmd.kp, cmd.kd, cmd.q_d, cmd.v_d)
    if any(len(a) != n for a in arrays):
        raise ValueError(f"command arrays of lengths {[len(a) for a in arrays]}, expected {n}")
    head = struct.pack(">qqi", int(cmd.utime), int(cmd.sensor_tick), n)
    return b"".join((_fingerprint("joint_command_t"), head, np.concatenate(arrays).astype(">f8").tobytes(),
                     _string(source)))


def encode_status(st: Status) -> bytes:
    """status_msg(st).encode() in one struct.pack."""
    text, solver = st.qp_status_text.encode("utf-8"), st.solver.encode("utf-8")
    c = st.contact
    return struct.pack(
        f">8sqqbb2bibbqiI{len(text)}sxI{len(solver)}sxddddiii18d", _fingerprint("controller_status_t"),
        int(st.utime), int(st.sensor_tick), int(st.mode), int(min(st.support, 2)), bool(c[0]), bool(c[1]),
        int(st.touchdown_count), int(st.touchdown_foot), bool(st.replan_request), int(st.plan_replan_index),
        int(st.qp_status),
        len(text) + 1, text, len(solver) + 1, solver, float(st.tick_us), float(st.model_us),
        float(st.assembly_us), float(st.solve_us), int(st.fallback_count), int(st.rejected_state_count),
        int(st.stale_state_count),
        *st.p_world_com_desired[:3], *st.p_world_com_measured[:3], *st.a_world_com_desired[:3],
        *st.p_world_swing_desired[:3], *st.disturbance_wrench[:6])


def balance_target(args) -> BalanceTarget:
    foot = {"none": -1, "left": 0, "right": 1}[args.one_foot]
    return BalanceTarget(sway_lateral_m=args.sway_lateral_m, sway_vertical_m=args.sway_vertical_m,
                         sway_hz=args.sway_hz, one_foot=foot, lift_height_m=args.lift_height_m,
                         shift_s=args.shift_s, lift_s=args.lift_s, hold_s=args.hold_s)


class ControllerNode:
    """Decode -> Controller.step -> encode. Kept apart from main() so tests can drive it on memq://."""

    def __init__(self, lc, controller: Controller, state_source: str, mode: str, target: BalanceTarget,
                 state_channel: str | None = None, lockstep_plan: bool = False, plan_wait_s: float = 2.0,
                 newest_only: bool = False, watchdog=None, sensors_rx=None):
        from atlas_lcm import footstep_plan_t, ground_truth_t, robot_state_t

        self.lc = lc
        self.ctrl = controller
        # Real time: on_state only keeps the newest state; flush() answers it once the socket is drained,
        # so a state that went stale in the queue is skipped (counted) instead of answered late.
        self.newest_only = newest_only
        self._latest: tuple | None = None
        self.stale_skipped = 0
        self._last_answer: tuple | None = None  # (state bytes, status bytes, command bytes)
        self.ctrl_tick = -1  # tick of the last state answered
        self.repeated_states = 0  # identical states answered again without a step
        self.mode = mode
        self.target = target
        self.plan = None
        self.ticks = 0
        self.rejects = lcm_util.RejectCounter("controller")
        self._gt, self._rs = ground_truth_t, robot_state_t
        self.state_source = state_source
        default = lcm_util.GROUND_TRUTH if state_source == "ground_truth" else lcm_util.STATE
        self.state_channel = state_channel or default
        lc.subscribe(self.state_channel, self.on_state)
        self.lockstep_plan = lockstep_plan and mode == "walk"
        self.plan_wait_s = plan_wait_s
        self.awaited_utime: int | None = None  # plan.utime we wait for before answering more states
        self.wait_started = 0.0
        self.held: list = []  # states received while waiting for a plan
        self.walk_start_utime: int | None = None
        self.walk_started = False
        self.plan_waits = 0
        self.plan_wait_timeouts = 0
        self.replan_requests = 0  # tube replans asked for (ControllerConfig.tube_replan)
        self.awaiting_touchdown = False  # the wait is for a touchdown's plan (not the walk's start)
        self.plans_heard_at_wait = 0
        self.stand = StandFallback(controller.robot.sole_length, controller.robot.sole_width)
        self.ctrl_utime = 0  # utime of the last state stepped
        self._fp = footstep_plan_t
        if mode == "walk":
            lc.subscribe(lcm_util.WALKING_PLAN, self.on_plan)
        if self.lockstep_plan:
            lc.subscribe(lcm_util.FOOTSTEP_PLAN, self.on_footstep_plan)
        # link faults (services/controller/watchdog.py): the sensors' tick as the clock
        self.watchdog = watchdog
        self._last_cmd: Command | None = None
        # udpm: the sensors come on a socket of their own (lcm_rx.BatchReceiver), read when a state comes
        # and when the loop idles, never a wake-up of their own (1000 a second otherwise)
        self.sensors_rx = sensors_rx if watchdog is not None else None
        self._sensors_drained = 0.0
        self._last_state_wall = 0.0
        if watchdog is not None and sensors_rx is None:
            lc.subscribe(lcm_util.SENSORS, self.on_sensors)

    def on_sensors(self, channel, data, now: float | None = None):
        if data[:8] != _fingerprint("sensors_t"):
            self.rejects.reject("bad_sensors", f"{channel}: not a sensors_t ({len(data)} bytes)")
            return
        tick = self.watchdog.on_sensors(data, time.monotonic() if now is None else now)
        if tick is not None:
            self._answer_without_state(tick)

    def drain_sensors(self, until_tick: int | None = None) -> None:
        """The sensors queued on their own socket, with their kernel arrival times (monotonic clock):
        all of them, or (until_tick) one at a time until the newest is at least that tick -- one
        receive call per state in the steady state (a system call costs 6-15 us on this machine)."""
        rx = self.sensors_rx
        if rx is None:
            return
        offset = time.time() - time.monotonic()
        if until_tick is None:
            for t, channel, data in rx.drain():
                self.on_sensors(channel, data, t - offset)
            self._sensors_drained = time.monotonic()
            return
        while self.watchdog.sensor_tick < until_tick:
            got = next(rx.drain(1), None)
            if got is None:
                return
            self.on_sensors(got[1], got[2], got[0] - offset)

    def idle_drain_sensors(self) -> None:
        """From the loop's idle check: all queued sensors once no state has come for SENSOR_DRAIN_S
        (an outage: the watchdog must see the sensors run ahead), always once the state is lost (the
        watchdog then answers them itself), else every 0.1 s. While states come, on_state reads them."""
        if self.sensors_rx is None:
            return
        now = time.monotonic()
        if (self.watchdog.lost or now - self._last_state_wall > SENSOR_DRAIN_S
                or now - self._sensors_drained > 0.1):
            self.drain_sensors()

    def _answer_without_state(self, tick: int) -> None:
        tau, kp, kd, q_d, v_d, source = self.watchdog.fallback(tick, self._last_cmd)
        try:
            data = lcm_util.joint_command_msg(tick * 1000, tick, tau, kp, kd, q_d, v_d, source).encode()
        except (struct.error, ValueError, OverflowError) as e:  # a corrupt sensors tick: never crash
            self.rejects.reject("bad_sensors", f"tick {tick}: {e}")
            return
        self.lc.publish(lcm_util.COMMAND, data)
        self.watchdog.on_command(tick, data, time.monotonic())

    def poll_watchdog(self) -> None:
        action = self.watchdog.poll(time.monotonic()) if self.watchdog is not None else None
        if action is None:
            return
        if action[0] in ("lost", "answer"):
            if action[0] == "lost" and self.watchdog.counters["state_lost_events"] <= 5:
                log.warning("no state for tick %d within %.3f s: holding, then damping, until states come "
                            "again", action[1], self.watchdog.timeout_s)
            self._answer_without_state(action[1])
        else:
            self.lc.publish(lcm_util.COMMAND, self.watchdog.last_command)

    def on_footstep_plan(self, channel, data):
        try:
            msg = self._fp.decode(data)
        except Exception as e:  # noqa: BLE001
            self.rejects.reject("bad_footstep_plan", str(e))
            return
        plan = self.plan
        if plan is not None and not plan.is_finished(plan.rel_time(self.ctrl_utime)):
            return  # walking: the planner takes it at the next touchdown, where this node waits anyway
        if self.walk_start_utime is None or int(msg.utime) != self.walk_start_utime:
            self.walk_start_utime = int(msg.utime)
            self.walk_started = False

    def _await_plan(self, utime: int, touchdown: bool = False) -> None:
        if self.plan is not None and self.plan.utime == utime:
            return  # already here
        self.awaited_utime = utime
        self.awaiting_touchdown = touchdown
        self.plans_heard_at_wait = self.stand.plans_heard
        self.wait_started = time.monotonic()
        self.plan_waits += 1

    def _release(self) -> None:
        self.awaited_utime = None
        held, self.held = self.held, []
        for channel, data in held:
            self.on_state(channel, data)
        self.flush()

    def poll(self) -> None:
        """Main-loop check of the bounded plan wait (wall clock)."""
        if self.awaited_utime is not None and time.monotonic() - self.wait_started > self.plan_wait_s:
            self.plan_wait_timeouts += 1
            if self.awaiting_touchdown and self.stand.plans_heard == self.plans_heard_at_wait:
                # no WALKING_PLAN at all: dead (the held states wait, so kin is the touchdown tick's)
                self._planner_dead(f"no WALKING_PLAN for the touchdown at utime {self.awaited_utime} "
                                   f"within {self.plan_wait_s:.1f} s")
            else:
                log.warning("no WALKING_PLAN for utime %d within %.1f s: going on with the current plan",
                            self.awaited_utime, self.plan_wait_s)
            self._release()

    def _planner_dead(self, why: str) -> None:
        if self.stand.stop(self.ctrl_utime, self.ctrl.kin, self.ctrl.last_reference, why):
            log.warning("planner dead (%s): standing", self.stand.last_reason)
        else:
            log.warning("planner dead (%s): going on with the current plan", self.stand.last_reason)

    def on_plan(self, channel, data):
        from services.common.walking_plan import decode_plan

        self.stand.heard()
        try:
            plan, finite = decode_plan(data)
        except Exception as e:  # noqa: BLE001 - a bad plan must not stop the 1 kHz loop
            self.rejects.reject("bad_plan", str(e))
            return
        if not finite:
            self.rejects.reject("nonfinite_plan", f"plan {plan.replan_index}")
            return
        if plan.status != PLAN_OK:
            log.warning("walking plan %d refused (%s): keeping the previous plan", plan.replan_index,
                        plan.status_reason)
            if self.awaited_utime is not None and plan.utime == self.awaited_utime:
                self._release()  # the planner's answer to the awaited tick: go on with the plan in force
            return
        if not self.stand.accepts(plan):
            log.warning("walking plan %d from utime %d: older than the stop at %d, ignored",
                        plan.replan_index, plan.utime, self.stand.stop_utime)
            return
        self.plan = plan
        # The plan computed from the awaited tick releases the wait. If the planner missed that
        # tick's state (a dropped datagram) it plans from its newest older state: accept that too
        # rather than stall (not bit-reproducible then, but the walk goes on).
        if self.awaited_utime is not None and (self.awaited_utime - PLAN_STATE_SLACK_US
                                               <= plan.utime <= self.awaited_utime):
            if plan.utime != self.awaited_utime:
                log.warning("plan from utime %d answers the wait for %d (planner missed a state)",
                            plan.utime, self.awaited_utime)
            self._release()

    def on_state(self, channel, data):
        if self.watchdog is not None:
            try:  # a state is never ahead of the sensors: a corrupt tick field does not count
                tick = watchdog_mod.message_tick(data)
            except struct.error:
                tick = -1
            self.drain_sensors(until_tick=tick)  # the sensors of this tick came before its state
            self._last_state_wall = time.monotonic()
            if 0 <= tick <= max(self.watchdog.sensor_tick, 0):
                self.watchdog.on_state(tick)
        if self.awaited_utime is not None:
            self.held.append((channel, data))
            return
        if self.newest_only:
            if self._latest is not None:
                self.stale_skipped += 1
            self._latest = (channel, data)
            return
        self._answer(channel, data)

    def flush(self) -> None:
        """Answer the newest state received (newest_only mode); called once the socket is drained."""
        if self._latest is not None:
            channel, data = self._latest
            self._latest = None
            self._answer(channel, data)

    def _answer(self, channel, data):
        t0 = time.perf_counter()
        if self._last_answer is not None and data == self._last_answer[0]:
            # The same state again (the sim republishes tick 0 while the stack starts): the same answer,
            # without a second step, so the controller's state does not depend on how many copies came.
            self.repeated_states += 1
            self.lc.publish(lcm_util.CONTROLLER_STATUS, self._last_answer[1])
            self.lc.publish(lcm_util.COMMAND, self._last_answer[2])
            if self.watchdog is not None:
                self.watchdog.on_command(self.ctrl_tick, self._last_answer[2], time.monotonic())
            return
        try:
            st = decode_state(data, self.state_source == "ground_truth")
        except Exception as e:  # noqa: BLE001
            # Undecodable: we do not know its tick; nothing can be answered reliably.
            self.rejects.reject("undecodable_state", str(e))
            return
        if st.source and st.source != self.state_source:
            self.rejects.reject("wrong_source", f"state source {st.source!r} on {channel}")
        reference = self.plan if (self.mode == "walk" and self.plan is not None) else self.target
        if self.stand.target is not None:
            reference = self.stand.target
        cmd, status = self.ctrl.step(st, reference)
        if status.qp_status == QP_BAD_STATE:
            self.rejects.reject("bad_state", status.qp_status_text)
        status.stale_state_count = self.stale_skipped
        cmd_bytes = encode_command(cmd)
        status.tick_us = (time.perf_counter() - t0) * 1e6  # decode + step + encode
        # Lockstep: status first (CONTRACTS: the planner replans from the touchdown it reports before
        # the sim steps on). Real time (newest_only): the command first, the sim is waiting for it.
        if not self.newest_only:
            status_bytes = encode_status(status)
            self.lc.publish(lcm_util.CONTROLLER_STATUS, status_bytes)
            self.lc.publish(lcm_util.COMMAND, cmd_bytes)
        else:
            self.lc.publish(lcm_util.COMMAND, cmd_bytes)
            status_bytes = encode_status(status)
            self.lc.publish(lcm_util.CONTROLLER_STATUS, status_bytes)
        self._last_answer = (bytes(data), status_bytes, cmd_bytes)
        self.ticks += 1
        self.ctrl_tick, self._last_cmd = st.tick, cmd
        if status.qp_status != QP_BAD_STATE:
            self.ctrl_utime = st.utime
        if self.watchdog is not None:
            self.watchdog.on_command(st.tick, cmd_bytes, time.monotonic())
        if self.lockstep_plan and status.qp_status != QP_BAD_STATE:
            if (self.walk_start_utime is not None and not self.walk_started
                    and st.utime >= self.walk_start_utime):
                self.walk_started = True
                self._await_plan(st.utime)
            elif status.touchdown_foot >= 0 and self.plan is not None and self.stand.target is None:
                self._await_plan(st.utime, touchdown=True)
            elif status.replan_request and self.stand.target is None:  # tube replan or recovery step
                self.replan_requests += 1
                self._await_plan(st.utime)
        elif self.mode == "walk" and status.qp_status != QP_BAD_STATE:
            why = self.stand.realtime_check(st.utime, status.touchdown_foot >= 0, self.plan is not None,
                                            self.ctrl.last_reference)
            if why:
                self._planner_dead(why)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m services.controller", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lcm-url", default=None)
    ap.add_argument("--state", choices=["ground_truth", "estimated"], default="ground_truth")
    ap.add_argument("--config", default=None, help="JSON overrides of ControllerConfig")
    ap.add_argument("--solver", default=None, choices=list(SOLVERS),
                    help="QP back-end (the same as --set solver.name=NAME)")
    ap.add_argument("--form", default=None, choices=["reduced", "full"])
    ap.add_argument("--mode", choices=["balance", "walk"], default="walk")
    ap.add_argument("--sway-lateral-m", type=float, default=0.0, help="lateral sine amplitude [m]")
    ap.add_argument("--sway-vertical-m", type=float, default=0.0, help="vertical sine amplitude [m]")
    ap.add_argument("--sway-hz", type=float, default=0.25, help="sway frequency [Hz]")
    ap.add_argument("--one-foot", choices=["none", "left", "right"], default="none",
                    help="shift the weight onto this foot, then lift the other")
    ap.add_argument("--lift-height-m", type=float, default=0.05)
    ap.add_argument("--shift-s", type=float, default=2.0, help="weight-shift duration [s]")
    ap.add_argument("--lift-s", type=float, default=1.0, help="foot-lift duration [s]")
    ap.add_argument("--hold-s", type=float, default=3.0, help="time the lifted foot stays up [s]")
    ap.add_argument("--lockstep-plan", action="store_true",
                    help="wait for the plan computed from the start / touchdown tick before going on")
    ap.add_argument("--plan-wait-s", type=float, default=2.0, help="bound of that wait (wall clock) [s]")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="override a ControllerConfig field, VALUE as JSON, e.g. --set "
                         "contact.toe_off_free_pitch=true (repeatable; services/common/overrides.py)")
    ap.add_argument("--realtime", action="store_true",
                    help="answer only the newest queued state (older ones are skipped and counted)")
    ap.add_argument("--state-timeout-s", type=float, default=0.0,
                    help="link watchdog (docs/FAULTS.md), 0 = off: subscribe ATLAS_SENSORS; a sensor tick "
                         "without a state for this long (wall clock, lockstep) or 5 ticks (real time) is "
                         "answered with the held command, then joint damping; an unanswered command is "
                         "sent again after this long (lockstep)")
    ap.add_argument("--busy-poll-us", type=float, default=0.0,
                    help="after each wake-up, poll for the next state this long before blocking: keeps "
                         "the CPU from going idle between states (a halted virtual CPU wakes slowly)")
    ap.add_argument("--log-level", default="INFO")
    return ap


def config_from_args(ap: argparse.ArgumentParser, args: argparse.Namespace) -> ControllerConfig:
    """ControllerConfig: Table I defaults, then --config, then the --set items, then --solver /
    --form (a bad name or value: ap.error naming it)."""
    try:
        sections = parse_sets(args.set)
        solver = {k: v for k, v in (("name", args.solver), ("form", args.form)) if v is not None}
        if solver:
            sections = deep_update(sections, {"solver": solver})
        return load_config(args.config, **sections)
    except ConfigError as e:
        ap.error(str(e))


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    lcm_util.setup_logging("controller", args.log_level)
    cfg = resolve_predict_ticks(config_from_args(ap, args), args.realtime)
    ctrl = Controller(cfg)
    lc = lcm_util.make_lcm(args.lcm_url)
    watchdog = None
    if args.state_timeout_s > 0:
        watchdog = watchdog_mod.LinkWatchdog(args.state_timeout_s, args.realtime)
    sensors_rx = None
    if watchdog is not None and lcm_util.resolve_url(args.lcm_url).startswith("udpm://"):
        from services.common.lcm_rx import BatchReceiver

        sensors_rx = BatchReceiver(args.lcm_url, channels=[lcm_util.SENSORS])
    node = ControllerNode(lc, ctrl, args.state, args.mode, balance_target(args),
                          lockstep_plan=args.lockstep_plan, plan_wait_s=args.plan_wait_s,
                          newest_only=args.realtime, watchdog=watchdog, sensors_rx=sensors_rx)
    log.info("QP controller (%s, %s form) on %s, state from %s, mode %s, solved for the state %g ticks "
             "ahead", cfg.solver.name, cfg.solver.form, lcm_util.resolve_url(args.lcm_url),
             node.state_channel, args.mode, cfg.predict_ticks)
    channels = [node.state_channel] + ([lcm_util.WALKING_PLAN] if args.mode == "walk" else [])
    channels += [lcm_util.FOOTSTEP_PLAN] if node.lockstep_plan else []
    lcm_util.receive_only(lc, args.lcm_url, channels, log)
    lcm_util.realtime_process_setup(log)

    def idle():
        node.poll()
        node.flush()
        node.idle_drain_sensors()
        node.poll_watchdog()

    # a lost state is answered within LOST_GRACE_S: the loop then wakes every ms, else every 10 ms; in
    # real time every ms while no state comes, so that an outage is seen within 5 ms (+1)
    idle_ms = 1 if args.realtime else 10
    timeout_ms = (lambda: 1 if watchdog.lost else idle_ms) if watchdog is not None else 10
    lcm_util.spin(lc, timeout_ms, on_idle=idle, drain=args.realtime, busy_poll_s=args.busy_poll_us * 1e-6)
    log.info("answered %d states (%d repeated ones again), %d fallbacks, %d rejected, %d stale skipped",
             node.ticks, node.repeated_states, ctrl.fallback_count, ctrl.rejected_count, node.stale_skipped)
    if node.plan_waits:
        log.info("waited for %d plans, %d timeouts; %d replan requests", node.plan_waits,
                 node.plan_wait_timeouts, node.replan_requests)
    if node.rejects.total:
        log.warning("rejected messages: %s", dict(node.rejects.counts))
    write_counters(node, ctrl)
    return 0


def write_counters(node: ControllerNode, ctrl: Controller) -> None:
    """The node's counters at exit into $ATLAS_COUNTERS_DIR/controller.json (the scenario report's)."""
    import json
    import os
    from pathlib import Path

    out = os.environ.get("ATLAS_COUNTERS_DIR")
    if not out:
        return
    c = {"states_answered": node.ticks, "fallbacks": ctrl.fallback_count,
         "rejected_states": ctrl.rejected_count, "plan_wait_timeouts": node.plan_wait_timeouts,
         **node.stand.counters,
         **{f"rejected_{k}": v for k, v in node.rejects.counts.items()}}
    if node.watchdog is not None:
        c.update(node.watchdog.counters)
    Path(out, "controller.json").write_text(json.dumps(c))
