"""The robot state every service passes around, free of LCM.

Convention (docs/CONTRACTS.md): pinocchio free-flyer order.
  q = [p_world_pelvis (3) m, quat_world_pelvis x y z w (4), joints (30) rad]
  v = [pelvis linear velocity in the pelvis frame (3) m/s, pelvis angular velocity in the pelvis
       frame (3) rad/s, joints (30) rad/s]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NUM_JOINTS = 30
NQ = 7 + NUM_JOINTS
NV = 6 + NUM_JOINTS


class StateError(ValueError):
    """A state or sensor message that must not be used (wrong size, NaN/inf, stale)."""


@dataclass
class RobotState:
    utime: int  # sim time of the sensor sample [us]
    tick: int  # sensor tick index
    q: np.ndarray  # (NQ,)
    v: np.ndarray  # (NV,)
    contact: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=bool))  # left, right
    force_z: np.ndarray = field(default_factory=lambda: np.zeros(2))  # normal force per foot [N]
    source: str = "ground_truth"

    def validate(self) -> RobotState:
        """Raise StateError unless sizes are right and every number is finite; return self."""
        if self.q.shape != (NQ,) or self.v.shape != (NV,):
            raise StateError(
                f"state tick {self.tick}: q{self.q.shape} v{self.v.shape}, expected ({NQ},) ({NV},)"
            )
        if not (np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.v))):
            raise StateError(f"state tick {self.tick}: non-finite value in q or v")
        if not np.all(np.isfinite(self.force_z)):
            raise StateError(f"state tick {self.tick}: non-finite foot force")
        n = np.linalg.norm(self.q[3:7])
        if abs(n - 1.0) > 1e-3:
            raise StateError(f"state tick {self.tick}: base quaternion norm {n:.6f} is not 1")
        return self

    @property
    def t(self) -> float:
        """Sim time [s]."""
        return self.utime * 1e-6
