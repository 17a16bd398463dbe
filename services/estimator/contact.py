"""Foot contact from the ankle force/torque sensors: hysteresis, and sensor health checks.

A foot is in contact when the normal force Fz of its ankle F/T sensor (foot frame, the force the
ground applies to the foot) rises above fz_on, and leaves contact when it falls below fz_off
(fz_off < fz_on, so sensor noise near one threshold cannot make the state chatter). Atlas weighs
~1700 N: the defaults (on 150 N, off 60 N, i.e. ~9 % and ~4 % of the weight) call a foot a
stance foot only once it carries real load, which is what the kinematic measurement of the base
filter needs (a lightly touching foot may still slide or roll).

Stance anchor: contact alone does not make a foot a stationary point for the base filter. A foot
that has just touched down is often still moving: the heel or an edge strikes first while the sole
centre is still centimetres up, the foot bounces off (Fz back to ~0 for a few ms) or scuffs along
the ground with a light load while swinging. Anchoring it at the contact edge would carry that
motion into every later estimate (measured: a 2-3 mm height error per step in the walking log).
So a foot in contact is an anchor only once it is loaded (fz_anchor_n) and its sole, as predicted
from the base filter's velocity and the leg kinematics, has been still (v_anchor_mps) for
anchor_ticks; until then its remembered position follows the kinematics (the base filter's
caller re-anchors it every tick). An anchored foot whose predicted sole speed stays above
v_slip_mps is slipping (the accelerometer-propagated base velocity disagrees with the foot being
still) and is released until it is still again.

Health: a reading that is not finite is invalid. A sensor is "stuck" when all six components
repeat bit for bit for stuck_ticks consecutive samples: a live sensor always has noise. Readings
that are exactly zero are not called stuck (a noise-free simulator reports exactly zero for a
foot in the air); a sensor stuck at zero therefore reads as an unloaded foot.

Fallback for a bad sensor: the accelerometer measures the total external force on the robot
divided by its mass (specific force f, world frame: m f_z = sum of the ground's vertical forces,
treating the pelvis acceleration as the centre-of-mass acceleration), so the bad foot's normal
force is estimated as max(0, m f_z - Fz_other). If both sensors are bad, the load is split evenly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ContactConfig:
    fz_on_n: float = 150.0  # contact starts above this normal force [N]
    fz_off_n: float = 60.0  # contact ends below this normal force [N]
    stuck_ticks: int = 20  # identical consecutive readings that flag a stuck sensor [ticks]
    # Anchoring (module docstring, "Stance anchor"): a foot in contact becomes a stance anchor once
    # it carries more than fz_anchor_n and its sole has moved slower than v_anchor_mps for
    # anchor_ticks consecutive ticks; an anchored foot whose sole moves faster than v_slip_mps for
    # slip_ticks consecutive ticks is slipping and is released.
    fz_anchor_n: float = 250.0  # [N]
    v_anchor_mps: float = 0.05  # [m/s]
    anchor_ticks: int = 10  # [ticks]
    v_slip_mps: float = 0.1  # [m/s]
    slip_ticks: int = 3  # [ticks]


class FootContact:
    """Contact state and health of one foot's F/T sensor."""

    def __init__(self, config: ContactConfig = ContactConfig()):
        if not config.fz_off_n < config.fz_on_n:
            raise ValueError(f"contact hysteresis: fz_off_n {config.fz_off_n} N must be below "
                             f"fz_on_n {config.fz_on_n} N")
        self.config = config
        self.contact = False
        self.force_z = 0.0  # normal force in use [N] (measured, or the fallback estimate)
        self._last: list[float] = []
        self._repeat = 0
        self.stuck = False
        self.valid = False
        self.anchored = False  # stance anchor of the base filter (module docstring)
        self._anchor_count = 0

    def check(self, wrench: np.ndarray) -> bool:
        """Update the health flags with a new 6-vector reading; return True if usable."""
        vals = wrench.tolist()
        if not math.isfinite(sum(vals)):
            self.valid = False
            self._repeat = 0
            return False
        if vals == self._last and any(vals):
            self._repeat += 1
        else:
            self._repeat = 0
            self._last = vals
        self.stuck = self._repeat >= self.config.stuck_ticks
        self.valid = not self.stuck
        return self.valid

    def update(self, fz: float) -> bool:
        """Apply the hysteresis to a normal force [N]; returns True on a touchdown (rising edge)."""
        self.force_z = fz
        was = self.contact
        if self.contact:
            self.contact = fz > self.config.fz_off_n
        else:
            self.contact = fz > self.config.fz_on_n
        return self.contact and not was

    def update_anchor(self, speed: float, allow_slip: bool = True) -> str | None:
        """Anchor state after this tick's `update`, given the sole's world speed [m/s] predicted
        from the base velocity and the leg kinematics. Returns "anchored" on the tick the foot
        becomes an anchor, "slip" on the tick an anchored foot is released, else None.
        allow_slip False: the predicted speed is not trusted (just after a sensor gap), no release."""
        c = self.config
        if not self.contact:
            self.anchored = False
            self._anchor_count = 0
            return None
        if not self.anchored:
            if self.force_z > c.fz_anchor_n and speed < c.v_anchor_mps:
                self._anchor_count += 1
                if self._anchor_count >= c.anchor_ticks:
                    self.anchored = True
                    self._anchor_count = 0
                    return "anchored"
            else:
                self._anchor_count = 0
            return None
        if speed > c.v_slip_mps and allow_slip:
            self._anchor_count += 1
            if self._anchor_count >= c.slip_ticks:
                self.anchored = False
                self._anchor_count = 0
                return "slip"
        else:
            self._anchor_count = 0
        return None

    def reset(self, fz: float) -> None:
        """Initial contact state from a first force sample [N] (above the midpoint = contact);
        a foot in contact at the start is an anchor (the robot starts standing still)."""
        self.force_z = fz
        self.contact = fz > 0.5 * (self.config.fz_on_n + self.config.fz_off_n)
        self.anchored = self.contact
        self._anchor_count = 0
