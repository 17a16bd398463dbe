"""Constants shared by the simulator and every service (one value each)."""

GRAVITY_MPS2 = 9.81  # [m/s^2], world -z; pybullet is set to it and pinocchio's model default is the same

# The simulator's safety fallback when a tick has no fresh command (docs/CONTRACTS.md "Safety"): the
# last command held for FALLBACK_HOLD_S, then joint damping; the controller's link watchdog does the same.
FALLBACK_HOLD_S = 0.05  # [s]
FALLBACK_DAMPING_GAIN_S = 0.03  # damping kd = this x effort limit [s]


def fallback_damping_kd(effort, i_min, gain_s: float, dt_s: float):
    """kd of the damping fallback: gain_s x effort limit, capped at i_min / dt_s (the child link's
    smallest principal inertia) so that the explicit -kd v stays stable at the tick (kd dt / I <= 1)."""
    import numpy as np

    return np.minimum(gain_s * np.asarray(effort, dtype=float), np.asarray(i_min, dtype=float) / dt_s)
