"""Named values of the status, mode and support fields of the LCM messages (lcmtypes/*.lcm).

Every node and tool uses these names instead of the bare numbers (docs/CONTRACTS.md).
"""

# walking_plan_t.status: != PLAN_OK means the footsteps were refused and the controller keeps its plan
PLAN_OK = 0
PLAN_INVALID_FOOTSTEPS = 1
PLAN_SOLVER_FAILURE = 2

# walking_phase_t.support and controller_status_t.support (SUPPORT_NONE: no foot in contact,
# controller_status_t only)
SUPPORT_DOUBLE = 0
SUPPORT_LEFT = 1  # left stance (right foot swings)
SUPPORT_RIGHT = 2
SUPPORT_NONE = 3

# controller_status_t.mode
MODE_HOLD = 0  # idle / holding the last safe command (bad state)
MODE_BALANCE = 1
MODE_WALK = 2
MODE_FALLBACK = 3  # failed QP or failed checks: gravity compensation plus joint damping

# controller_status_t.qp_status
QP_OK = 0
QP_BAD_STATE = 1  # the state was rejected before the QP
QP_FAILED = 2  # the solver failed or its solution failed the checks

# service_status_t.status
SERVICE_OK = 0
SERVICE_DEGRADED = 1
SERVICE_ERROR = 2
