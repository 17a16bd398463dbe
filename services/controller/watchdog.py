"""The controller node's link watchdog (docs/FAULTS.md): the sim's ATLAS_SENSORS tick is the clock the
controller checks its state input and its command output against.

* Missing state: the sensors of tick k came, the state of tick k did not -- in lockstep within
  `state_timeout_s` of wall time (the sim waits for every command, so sim time stands still: the
  loss is noticed at the first tick without a state, well within 5 ms of sim time), in real time once
  the sensors run `realtime_lost_ticks` (5 ms) ahead of the newest state. The node then answers the
  sensor ticks itself: the last command re-stamped for `hold_s` of sim time after the last state,
  then joint damping as the simulator's own fallback (tau = -kd_damp v), until a state comes again.
* Lost command (lockstep): no sensors newer than the tick just answered within `state_timeout_s`:
  the command is sent again (the sim drops a second copy of a tick it already has as a duplicate).
"""

from __future__ import annotations

import struct

import numpy as np

from services.common import atlas_model as am
from services.common.constants import FALLBACK_DAMPING_GAIN_S, FALLBACK_HOLD_S, fallback_damping_kd

DT_S = 1e-3
MAX_RESENDS = 20  # copies of one command at most (the sim has stopped, or is gone)
# lockstep, once the state is lost: a sensor tick is answered by the watchdog when no state came this
# long after it (a state that does come wins, so a returning estimator is not raced) [s of wall clock]
LOST_GRACE_S = 0.002
MAX_TICK_JUMP = 100_000  # a sensors tick this far past the newest one (100 s) is corrupt, not news


def damping_gains() -> np.ndarray:
    """(30,) kd of the damping fallback, as the simulator computes it (constants.fallback_damping_kd),
    from the model's inertias."""
    joints = [am.JOINT_BY_NAME[n] for n in am.JOINT_NAMES]  # command order
    i_min = [float(np.linalg.eigvalsh(am.LINK_BY_NAME[j.child].inertia_matrix()).min()) for j in joints]
    return fallback_damping_kd([j.effort for j in joints], i_min, FALLBACK_DAMPING_GAIN_S, DT_S)


def message_tick(data: bytes) -> int:
    """The tick of a sensors_t or robot_state_t message (fingerprint, utime, tick) without decoding it."""
    return struct.unpack_from(">q", data, 16)[0]


class LinkWatchdog:
    def __init__(self, state_timeout_s: float, realtime: bool, realtime_lost_ticks: int = 5):
        self.timeout_s = state_timeout_s
        self.realtime = realtime
        self.lost_ticks = realtime_lost_ticks
        self.sensor_tick = -1  # newest sensors tick seen
        self.sensor_wall = 0.0  # when it came (wall clock)
        self.state_tick = -1  # newest state tick received (-1: none yet, the watchdog is not armed)
        self.lost = False  # answering the sensors itself
        self.answered_tick = -1  # newest tick a command was published for (either path)
        self.answered_wall = 0.0
        self.last_command: bytes | None = None
        self.resends = 0
        self.counters = {"state_lost_events": 0, "hold_ticks": 0, "damping_ticks": 0, "commands_resent": 0,
                         "sensors_rejected": 0}
        self._kd = damping_gains()

    # ---- inputs
    def on_sensors(self, data: bytes, now: float) -> int | None:
        """A sensors message; returns the tick to answer at once (lost mode) or None."""
        try:
            tick = message_tick(data)
        except struct.error:
            return None
        if tick <= self.sensor_tick:
            return None  # tick 0 republished at start-up, or a copy
        if tick - max(self.sensor_tick, 0) > MAX_TICK_JUMP:
            self.counters["sensors_rejected"] += 1  # a corrupt tick would stop the clock for good
            return None
        self.sensor_tick, self.sensor_wall = tick, now
        if self.state_tick < 0:
            return None
        if not self.lost and self.realtime and tick - self.state_tick >= self.lost_ticks:
            self._lose()
        return tick if self.lost and self.realtime and tick > self.answered_tick else None

    def on_state(self, tick: int) -> None:
        self.state_tick = max(self.state_tick, tick)
        self.lost = False

    def on_command(self, tick: int, data: bytes, now: float) -> None:
        if tick > self.answered_tick:
            self.resends = 0
        self.answered_tick, self.answered_wall, self.last_command = max(tick, self.answered_tick), now, data

    # ---- the main loop's check (wall clock)
    def poll(self, now: float) -> tuple[str, int] | None:
        """("lost", tick) when the state has just been lost, ("answer", tick) to answer a further tick
        without state, ("resend", tick) to send the last command again, or None."""
        if self.state_tick < 0 or self.realtime:
            return None
        if self.lost and self.sensor_tick > self.answered_tick and now - self.sensor_wall > LOST_GRACE_S:
            return ("answer", self.sensor_tick)
        if (not self.lost and self.sensor_tick > self.state_tick and self.sensor_tick > self.answered_tick
                and now - self.sensor_wall > self.timeout_s):
            self._lose()
            return ("lost", self.sensor_tick)
        if (self.last_command is not None and self.sensor_tick <= self.answered_tick
                and now - self.answered_wall > self.timeout_s and self.resends < MAX_RESENDS):
            self.resends += 1
            self.answered_wall = now
            self.counters["commands_resent"] += 1
            return ("resend", self.answered_tick)
        return None

    def _lose(self) -> None:
        self.lost = True
        self.counters["state_lost_events"] += 1

    # ---- the fallback command
    def fallback(self, tick: int, held) -> tuple:
        """(tau, kp, kd, q_d, v_d, source) for `tick` without a state: `held` (the last Command) within
        FALLBACK_HOLD_S of the last state, else joint damping."""
        if held is not None and (tick - self.state_tick) * DT_S <= FALLBACK_HOLD_S + 1e-9:
            self.counters["hold_ticks"] += 1
            return held.tau, held.kp, held.kd, held.q_d, held.v_d, "controller-hold"
        self.counters["damping_ticks"] += 1
        z = np.zeros(len(self._kd))
        return z, z, self._kd, z, z, "controller-damp"
