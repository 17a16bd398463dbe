"""Velocity command mode: footsteps generated online from WALK_VELOCITY_COMMAND, for teleoperation.

    python -m services.footsteps.teleop --lcm-url URL [--keys]      (make teleop LCM_URL=...)

The node listens to WALK_VELOCITY_COMMAND (walk_velocity_command_t: forward, sideways and yaw
rate; from `--keys`, a keyboard on this terminal, or any bridge, e.g. a gamepad's), the robot's state
and WALKING_PLAN, and keeps the walking stack's planner a FOOTSTEP_PLAN ahead of the robot:

* Standing, a non-zero command: footsteps from the feet where they stand, starting `--lead` s of sim
  time after the newest state.
* Walking, at every new plan the planner publishes (each touchdown): footsteps from the stance the
  swing in progress (or next) lands in, starting with the other foot. The planner takes a
  FOOTSTEP_PLAN that arrives while walking at the next touchdown, so every plan is walked for one
  footstep and the command reaches the feet one or two footsteps after it changes.
* Each plan is `--steps` footsteps at the command (`omni.at_velocity`: per footstep the command times
  the step period, within `StepBounds`) and one that brings the feet side by side: if this node
  stops, the robot walks those and stands.
* A zero command, or none for `--command-timeout` s of wall time: a plan of one footstep at half the
  last command and the closing one, so the walk slows over two footsteps and ends with the feet side
  by side.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time

import numpy as np

from services.common import lcm_util
from services.common.walking_plan import yaw_of_quat
from services.footsteps.core import Footstep, to_lcm
from services.footsteps.omni import Pose2, StepBounds, at_velocity, foothold, path_frame
from services.footsteps.walk_to import ground_height

log = logging.getLogger("teleop")

CHANNEL = lcm_util.WALK_VELOCITY_COMMAND


def landing_stance(plan, utime: int):
    """(feet (2, 3), quats (2, 4), the foot that swings next) once the swing in progress at `utime`,
    or the next one, has landed (WalkingPlan.next_touchdown); None when the plan has no swing left."""
    nxt = plan.next_touchdown(plan.rel_time(utime))
    return None if nxt is None else (nxt[0], nxt[1], 1 - nxt[2])


def velocity_footsteps(feet, quats, first_foot: int, cmd, period_s: float, n_steps: int,
                       bounds: StepBounds = StepBounds(), ground_z: float | None = None) -> list:
    """`n_steps` footsteps at the command (v_forward, v_left, yaw_rate) from the stance (feet, quats)
    starting with `first_foot`, then the closing footstep beside the last; a zero command (or
    n_steps 0) is the closing footstep alone: `first_foot` beside the other foot, square to it.
    ground_z: the height of the (flat) ground the footsteps are placed on [m]; None: the mean of the
    feet's heights. The node passes the terrain's: each plan's stance comes partly from measured sole
    heights, a few mm above the surface in contact, and footsteps placed there land with the foot
    slowing to rest just above the ground, touchdowns late by 30-90 ms a footstep."""
    feet = np.asarray(feet, dtype=float).reshape(2, 3)
    z = float(np.mean(feet[:, 2])) if ground_z is None else float(ground_z)
    moving = any(abs(c) > 1e-6 for c in cmd)
    steps = []
    if moving:
        # the path frame under the foot that stays (as `foothold` placed it), not midway between the
        # feet: in a stance that is half a step staggered the midway frame lags the last footstep by
        # half an increment, and each plan's first footstep would advance only half the command
        other = 1 - first_foot
        stance = Footstep(other, feet[other, 0], feet[other, 1], z,
                          yaw_of_quat(np.asarray(quats, dtype=float).reshape(2, 4)[other]))
        P = Pose2(*_frame_of(stance, bounds), stance.yaw)
        steps = at_velocity(P, first_foot, *cmd, period_s, n_steps, bounds, z)
    if steps:
        last = steps[-1]
    else:  # the foot that stays, as a footstep
        other = 1 - first_foot
        last = Footstep(other, feet[other, 0], feet[other, 1], z,
                        yaw_of_quat(np.asarray(quats, dtype=float).reshape(2, 4)[other]))
    P = Pose2(*_frame_of(last, bounds), last.yaw)
    return steps + [foothold(P, 1 - last.foot, bounds.step_width_m, z)]


def _frame_of(step, bounds: StepBounds) -> tuple[float, float]:
    """The path frame's origin under a footstep placed by `foothold`."""
    side = 0.5 * bounds.step_width_m if step.foot == 0 else -0.5 * bounds.step_width_m
    return step.x + math.sin(step.yaw) * side, step.y - math.cos(step.yaw) * side


class Teleop:
    def __init__(self, lc, state_source: str = "estimated", period_s: float = 0.8,
                 double_support_s: float = 0.15, n_steps: int = 3, lead_s: float = 0.3,
                 command_timeout_s: float = 0.5, bounds: StepBounds = StepBounds()):
        from atlas_lcm import walk_velocity_command_t

        from services.footsteps.walk_to import StackView

        self.lc = lc
        self.view = StackView(lc, state_source)
        self.period_s, self.double_support_s, self.n_steps = period_s, double_support_s, n_steps
        self.lead_s, self.command_timeout_s, self.bounds = lead_s, command_timeout_s, bounds
        self.cmd = (0.0, 0.0, 0.0)
        self.last_moving = (0.0, 0.0, 0.0)  # the last non-zero command walked (the stop slows from it)
        self.cmd_wall = -math.inf
        self.answered = None  # (plan_id, replan_index) of the WALKING_PLAN last answered
        self.sent_id = 0
        self.counters = {"commands": 0, "commands_rejected": 0, "plans_sent": 0}
        self._cmd_t = walk_velocity_command_t
        lc.subscribe(CHANNEL, self._on_command)

    def _on_command(self, _c, data):
        try:
            m = self._cmd_t.decode(data)
            cmd = (float(m.v_forward), float(m.v_left), float(m.yaw_rate))
            if not all(math.isfinite(c) for c in cmd):
                raise ValueError(f"non-finite command {cmd}")
        except Exception as e:  # noqa: BLE001 - a bad command is counted and ignored, never walked
            self.counters["commands_rejected"] += 1
            log.warning("WALK_VELOCITY_COMMAND rejected: %s", e)
            return
        self.counters["commands"] += 1
        self.cmd, self.cmd_wall = cmd, time.monotonic()

    def command(self) -> tuple[float, float, float]:
        """The command in force: zero once none came for command_timeout_s."""
        return self.cmd if time.monotonic() - self.cmd_wall <= self.command_timeout_s else (0.0, 0.0, 0.0)

    def _send(self, steps, utime: int) -> None:
        self.sent_id = max(self.sent_id, self.view.max_plan_id, int(utime // 1000)) + 1
        msg = to_lcm(steps, utime, self.sent_id, self.period_s, self.double_support_s)
        self.lc.publish(lcm_util.FOOTSTEP_PLAN, msg.encode())
        self.view.max_plan_id = self.sent_id
        self.counters["plans_sent"] += 1

    def step(self) -> None:
        """One decision (called every few ms): the plan to send now, if any (module docstring)."""
        view = self.view
        terrain = (view.terrain_spec or {}).get("name")
        if terrain not in (None, "flat"):
            if not self.counters.get("refused_terrain"):
                log.error("terrain %r: teleoperation places footsteps on flat ground only; no footsteps sent",
                          terrain)
            self.counters["refused_terrain"] = self.counters.get("refused_terrain", 0) + 1
            return
        answer = view.plans.get(self.sent_id)
        if answer is not None and answer.status != 0 and self.counters.get("refused_id") != self.sent_id:
            self.counters["refused_id"] = self.sent_id
            self.counters["plans_refused"] = self.counters.get("plans_refused", 0) + 1
            log.warning("the planner refused footstep plan %d: %s", self.sent_id, answer.status_reason)
        st = view.current_state()
        if st is None:
            return
        cmd = self.command()
        moving = any(abs(c) > 1e-6 for c in cmd)
        plan = view.latest_plan
        if view.walking():
            key = (plan.plan_id, plan.replan_index)
            if key == self.answered:
                return
            self.answered = key
            stance = landing_stance(plan, st.utime)
            if stance is None:
                return
            feet, quats, first = stance
            ground_z = ground_height(view.terrain_spec, *np.mean(np.asarray(feet)[:, :2], 0))
            if not moving and plan.is_final:
                return  # already stopping: the plan's window holds its last footstep
            if not moving:  # stop over two footsteps: one at half the last command, then the feet together
                half = tuple(0.5 * c for c in self.last_moving)
                steps = velocity_footsteps(feet, quats, first, half, self.period_s, 1, self.bounds, ground_z)
            else:
                self.last_moving = cmd
                steps = velocity_footsteps(feet, quats, first, cmd, self.period_s, self.n_steps, self.bounds,
                                           ground_z)
            self._send(steps, st.utime)
        elif moving and self.answered != ("standing", self.sent_id):
            P = path_frame(st.p_world_foot, st.quat_world_foot)
            _, left, dyaw = cmd
            first = 0 if (left > 1e-6 or (abs(left) <= 1e-6 and dyaw > 1e-6)) else 1
            self.last_moving = cmd
            ground_z = ground_height(view.terrain_spec, P.x, P.y)
            steps = velocity_footsteps(st.p_world_foot, st.quat_world_foot, first, cmd, self.period_s,
                                       self.n_steps, self.bounds, ground_z)
            self._send(steps, int(st.utime + self.lead_s * 1e6))
            self.answered = ("standing", self.sent_id)
            log.info("walking from (%.2f, %.2f, %.2f rad) at %s", P.x, P.y, P.yaw, cmd)

    def spin(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        t_end = math.inf if duration_s is None else time.monotonic() + duration_s
        while time.monotonic() < t_end and not (stop is not None and stop.is_set()):
            self.lc.handle_timeout(10)
            self.step()


KEYS = {"w": (0.1, 0, 0), "s": (-0.1, 0, 0), "a": (0, 0.05, 0), "d": (0, -0.05, 0), "q": (0, 0, 0.1),
        "e": (0, 0, -0.1)}


def keyboard(url: str, stop: threading.Event) -> None:
    """w/s: forward speed +-0.1 m/s, a/d: sideways +-0.05 m/s, q/e: yaw rate +-0.1 rad/s, space: stop,
    x: quit; publishes WALK_VELOCITY_COMMAND at 10 Hz."""
    import select
    import termios
    import tty

    from atlas_lcm import walk_velocity_command_t

    lc = lcm_util.make_lcm(url)
    v = [0.0, 0.0, 0.0]
    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    print(keyboard.__doc__.split(";")[0], "\r", file=sys.stderr)
    try:
        while not stop.is_set():
            if select.select([sys.stdin], [], [], 0.1)[0]:
                k = sys.stdin.read(1).lower()
                if k == "x":
                    stop.set()
                elif k == " ":
                    v = [0.0, 0.0, 0.0]
                elif k in KEYS:
                    v = [a + b for a, b in zip(v, KEYS[k], strict=True)]
                print(f"\rcommand: forward {v[0]:+.2f} m/s, left {v[1]:+.2f} m/s, yaw {v[2]:+.2f} rad/s ",
                      end="", file=sys.stderr)
            m = walk_velocity_command_t()
            m.utime = int(time.time() * 1e6)
            m.v_forward, m.v_left, m.yaw_rate = v
            lc.publish(CHANNEL, m.encode())
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.footsteps.teleop", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lcm-url", default=None,
                    help="the running stack's URL (the operator scenario prints it)")
    ap.add_argument("--state", choices=["estimated", "ground_truth"], default="estimated")
    ap.add_argument("--period", type=float, default=0.8, help="step period [s]")
    ap.add_argument("--double-support", type=float, default=0.15, help="[s]")
    ap.add_argument("--steps", type=int, default=3,
                    help="footsteps at the command per plan (then one closing)")
    ap.add_argument("--lead", type=float, default=0.3, help="from standing: start this long after the newest"
                    " state [s of sim time]")
    ap.add_argument("--command-timeout", type=float, default=0.5, help="no command this long: stop [s wall]")
    ap.add_argument("--duration", type=float, default=None, help="wall time to run [s] (default: until ^C)")
    ap.add_argument("--keys", action="store_true", help="drive it from this terminal's keyboard")
    ap.add_argument("--log-level", default="INFO")
    args = ap.parse_args(argv)
    if args.steps < 1 or not 0.3 <= args.period <= 5.0:
        ap.error("--steps must be >= 1 and --period within [0.3, 5] s")
    lcm_util.setup_logging("teleop", args.log_level)
    url = args.lcm_url or lcm_util.DEFAULT_URL
    node = Teleop(lcm_util.make_lcm(url), args.state, args.period, args.double_support, args.steps,
                  args.lead, args.command_timeout)
    stop = threading.Event()
    if args.keys:
        threading.Thread(target=keyboard, args=(url, stop), daemon=True).start()
    try:
        node.spin(args.duration, stop)
    except KeyboardInterrupt:
        pass
    log.info("counters %s", node.counters)
    return 0


if __name__ == "__main__":
    sys.exit(main())
