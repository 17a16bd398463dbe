"""Physical constants shared by the simulator and every service (one value each)."""

GRAVITY_MPS2 = 9.81  # [m/s^2], world -z; pybullet is set to it and pinocchio's model default is the same
