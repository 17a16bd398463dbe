"""Typed, frozen configuration of the DDP COM planner (paper Section II, IV-A).

Task weights (Q, R of the one-step cost, II-A), schedule and geometry, footstep limits and solver
settings are kept apart. Every number has its unit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.planner.gait import GaitRules

# Fallback sole size if services.common.atlas_model is not importable [m].
FALLBACK_FOOT_LENGTH_M = 0.26
FALLBACK_FOOT_WIDTH_M = 0.13


# Fallback inward / outward hip-yaw limits if services.common.atlas_model is not importable [rad]
# (Atlas's l_leg_hpz range; the right leg mirrors it).
FALLBACK_HIP_YAW_IN_RAD = 0.174358
FALLBACK_HIP_YAW_OUT_RAD = 0.786794


def _feet_relative_yaw_range() -> tuple[float, float]:
    """(min, max) of left-minus-right sole yaw [rad] the two hip-yaw joints allow together.

    The hip yaw (hpz) is the first joint of each leg and the only one about the pelvis's vertical;
    the roll and pitch joints after it leave a flat sole's yaw relative to the pelvis equal to the
    hip yaw. Both soles flat in a double support then need one pelvis yaw psi with
    y_left - psi in [lo_L, hi_L] and y_right - psi in [lo_R, hi_R], which exists only when
    lo_L - hi_R <= y_left - y_right <= hi_L - lo_R (toe-in limited by the two inward limits,
    2 x 0.174 rad; toe-out by the two outward ones, 2 x 0.787 rad)."""
    try:
        from services.common.atlas_model import JOINT_BY_NAME

        lo_l, hi_l = JOINT_BY_NAME["l_leg_hpz"].lower, JOINT_BY_NAME["l_leg_hpz"].upper
        lo_r, hi_r = JOINT_BY_NAME["r_leg_hpz"].lower, JOINT_BY_NAME["r_leg_hpz"].upper
    except Exception:  # pragma: no cover - only while the model module is missing
        lo_l, hi_l = -FALLBACK_HIP_YAW_IN_RAD, FALLBACK_HIP_YAW_OUT_RAD
        lo_r, hi_r = -FALLBACK_HIP_YAW_OUT_RAD, FALLBACK_HIP_YAW_IN_RAD
    return float(lo_l - hi_r), float(hi_l - lo_r)


def _foot_sole() -> tuple[float, float]:
    try:
        from services.common.atlas_model import FOOT_SOLE

        return float(FOOT_SOLE.length), float(FOOT_SOLE.width)
    except Exception:  # pragma: no cover - only while the model module is missing
        return FALLBACK_FOOT_LENGTH_M, FALLBACK_FOOT_WIDTH_M


@dataclass(frozen=True)
class CostWeights:
    """Diagonal Q (state) and R (control) of L = 1/2 (X - X*)' Q (X - X*) + 1/2 (u - u*)' R (u - u*).

    The paper plans "a COM trajectory that minimizes stance foot ankle torque": the ankle torque is
    Fz times the CoP offset from the foot centre, so R on (px, py) dominates and Q on the COM
    position is small; the COM then goes wherever the CoP needs it (as in Kajita's preview
    control, with the CoP error as the main cost). Height is tracked firmly (q_z) but Fz changes
    are penalised (r_fz), which sets a vertical bandwidth of (q_z / (r_fz m^2))^(1/4) ~ 4.6 rad/s
    and makes height changes smooth. All weights are per knot.
    """

    q_xy: float = 1.0  # COM x, y error [1/m^2]
    q_z: float = 1.0e4  # COM height error [1/m^2]
    q_vxy: float = 0.1  # COM x, y velocity error [s^2/m^2]
    q_vz: float = 100.0  # COM vertical velocity error [s^2/m^2]
    r_cop: float = 1.0e4  # CoP error (px, py): ankle torque per unit Fz [1/m^2]
    r_fz: float = 1.0e-3  # vertical force error [1/N^2]
    # One-sided cost of a CoP outside the support polygon of its knot (ddp.CopBounds, II-E), w/2 times
    # the squared distance outside [1/m^2]; 0 (the default) leaves the bounds out. At 1e6 (100 r_cop)
    # a CoP pulled 10 cm off its reference by the COM's state goes at most ~2 mm outside the feet; it
    # did not change the stairs' outcome under real-time delays (docs/experiments.md, 2026-12-24).
    w_cop_bound: float = 0.0

    def Q(self) -> np.ndarray:
        return np.diag([self.q_xy, self.q_xy, self.q_z, self.q_vxy, self.q_vxy, self.q_vz])

    def R(self) -> np.ndarray:
        return np.diag([self.r_cop, self.r_cop, self.r_fz])


@dataclass(frozen=True)
class SolverSettings:
    """DDP settings (II-C, II-D)."""

    max_iterations: int = 30
    tol_rel: float = 1e-4  # stop when |J_prev - J| <= tol_rel |J| + tol_abs (cost-to-go at X0)
    tol_abs: float = 1e-9
    # True: full DDP backward pass of II-C (with V_X f_XX, V_X f_uX, V_X f_uu); False: iLQR
    # (Gauss-Newton, those terms dropped). Default iLQR, measured: from the LQR initialisation of
    # II-B the trajectory is far from optimal, V_X is large and the second-order terms make the
    # first steps short (6 iterations on a 3-step replan against 2-3), while near the optimum both
    # converge to the same trajectory (same cost to 1e-6; tests/planner/test_ddp.py), since this
    # model is only mildly nonlinear (the Fz (x - px) / z coupling).
    second_order: bool = False
    reg_init: float = 0.0  # Levenberg-Marquardt mu: Quu + mu R (relative to R, so scale-free)
    reg_min: float = 1e-6
    reg_max: float = 1e8
    reg_factor: float = 10.0
    line_search: tuple[float, ...] = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.01)
    armijo: float = 1e-4  # accept a step if the actual decrease >= armijo * predicted


@dataclass(frozen=True)
class FootstepLimits:
    """What the planner accepts (else WALKING_PLAN status 1 with the reason).

    Reach: horizontal distance from the landing foothold to the stance foot (the other foot) it
    steps from; the paper's longest step was 0.8 m, so 0.9 m leaves margin. Height: vertical
    change from the stance sole to the landing sole (the paper climbed 0.2 m stairs).

    Relative yaw: the landing sole's yaw minus the stance sole's (left minus right) must lie in the
    range the two hip-yaw joints reach together (`_feet_relative_yaw_range`: toe-in up to 0.349 rad,
    toe-out up to 1.574 rad); beyond it the feet cannot both lie flat at their footholds.

    Speed: a footstep whose swing foot travels d [m] in a step period T moves the point between the
    feet, and with it the COM, d / 2 in T. A walking model is an inverted pendulum of length h over
    its stance foot (the COM height, `com_height_m`): on its arc the COM needs the centripetal
    acceleration v^2 / h, which gravity alone supplies (the stance foot cannot pull), so walking needs
    the Froude number v^2 / (g h) <= 1, v <= sqrt(g h) (2.77 m/s at 0.78 m; people change to running
    near 0.5). `max_froude` is that bound on the mean COM speed of each footstep."""

    max_step_reach_m: float = 0.9
    feet_relative_yaw_range_rad: tuple[float, float] = field(default_factory=_feet_relative_yaw_range)
    max_froude: float = 1.0
    max_step_height_m: float = 0.3
    min_lateral_separation_m: float = 0.0  # landing foot must be on its own side of the stance foot
    min_step_period_s: float = 0.3
    max_step_period_s: float = 5.0
    min_double_support_s: float = 0.02


@dataclass(frozen=True)
class StepAdjustSettings:
    """The next footstep's horizontal position as a DDP parameter (Section VI: "foot steps ... treated
    as parameters in DDP ... along with viable regions").

    The parameter e = (e_fwd, e_left) [m] is the offset of the next footstep's sole centre from its
    nominal foothold in that footstep's heading frame, held constant along the trajectory; the
    viable region is the reachable box below around the nominal foothold (outward / inward: away
    from / toward the stance foot). w_step [1/m^2] weighs 1/2 |e|^2 against the trajectory cost
    (the price of leaving the footstep planner's choice); a linear term makes the nominal foothold
    the optimum when the COM is where the plan in force expected it (ddp.FootholdParameter), and
    deviations inside deadband_m are not answered at all. Applied only on flat ground (the stance
    sole and the foothold level within flat_tolerance_m, zero pitch and roll); elsewhere the
    nominal foothold is kept. Off: the planner is the paper's, bit for bit."""

    enabled: bool = False
    forward_m: float = 0.20
    backward_m: float = 0.20
    outward_m: float = 0.20
    inward_m: float = 0.05
    w_step: float = 1.0e4
    # the COM's deviation from the plan in force counts only beyond this capture-point error [m]
    # (Planner._expected_state): the walk's own tracking error leaves the footholds nominal
    deadband_m: float = 0.05
    flat_tolerance_m: float = 0.01
    # the footsteps after the moved one move with it (the same horizontal offset, while they stay
    # level at its height): the stride after a moved foothold keeps its planned length, and the
    # walk goes on from where the push sent it instead of stretching back to the nominal line
    shift_following: bool = True

    def box(self, foot: int) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds of e for a footstep of foot 0 (left) / 1 (right) [m]."""
        if foot == 0:  # left: outward is +y of its heading frame
            return np.array([-self.backward_m, -self.inward_m]), np.array([self.forward_m, self.outward_m])
        return np.array([-self.backward_m, -self.outward_m]), np.array([self.forward_m, self.inward_m])


@dataclass(frozen=True)
class RecoveryStepSettings:
    """The recovery step the planner plans when the standing controller asks for one (issue 17 item
    4, ControllerConfig.recovery): one foot steps to where the capture point will be at its
    touchdown (the stance foot's centre as the pendulum's base over the single support), beyond it by
    beyond_m, within reach of the stance foot; the other foot then comes beside it. The foot on the
    side the capture point left the polygon steps; fore and aft, the one it reaches with the shorter
    step."""

    step_period_s: float = 0.6
    double_support_s: float = 0.1
    cop_reach: float = 0.8  # share of the stance sole's half length / width the CoP may go out to
    beyond_m: float = 0.05
    max_forward_m: float = 0.6
    max_backward_m: float = 0.4
    max_outward_m: float = 0.35
    step_width_m: float = 0.22


@dataclass(frozen=True)
class PlannerConfig:
    """Model, schedule and geometry of the planner (Section II)."""

    mass_kg: float = 173.2  # point mass m [kg] (the lead passes the model's total mass)
    # Walking COM height above the stance sole [m]: ~0.1 m below the nominal stance's 0.876 m, so the
    # bent knees leave the swing leg the reach it needs at touchdown (measured in the in-process walk:
    # 0.876 m stretches the swing knee straight and the heel lands short at 0.4 m steps; 0.78 m with
    # cop_offset_x_m = 0.05 walks 10 x 0.45 m).
    com_height_m: float = 0.78
    # COM height above the support in the double supports [m] (None: com_height_m throughout, the
    # paper's constant height). Set, the height reference rises from it to com_height_m at the middle
    # of each single support and back (sin^2 of the share of the single support): low hips let the
    # swing leg reach a long step at touchdown, higher ones at mid-stance keep the stance knee and
    # ankle from their limits (the arc of human walking the paper's Section VI asks for).
    com_height_double_support_m: float | None = None
    dt_s: float = 0.01  # knot spacing [s]
    horizon_steps: int = 3  # footsteps optimised per replan (IV-A)
    first_double_support_s: float = 0.8  # weight shift before the first step from standing [s]
    final_double_support_s: float = 1.0  # COM comes to rest between the feet after the last step [s]
    swing_clearance_m: float = 0.10  # swing apex above the higher foothold / terrain in between [m]
    # Swing-foot height profile (II: "a quintic spline in Cartesian space" between the footholds):
    # "apex" rises to swing_clearance_m above the higher foothold at mid-swing and comes down to the
    # target (needed over stair risers); "chord" follows the straight line between the footholds
    # with the horizontal quintic's timing, plus a rest-to-rest bump of swing_clearance_m (on a
    # ramp the sole then stays parallel to the surface: "apex" lifts the foot a whole stride's
    # rise, 0.38 m on the 0.4 rad ramp, in half a swing, and the second half comes down steeper
    # than the ramp, into it).
    swing_height_profile: str = "apex"
    # "chord": the bump ends this far below the target foothold, so the sole, which arrives parallel
    # to a ramp, meets it with a small downward push instead of hovering millimetres above it when
    # the foot lags the spline (the controller confirms the touchdown by force) [m]
    swing_land_depth_m: float = 0.01
    terrain_samples: int = 12  # height queries along the swing line when a terrain is given
    # Shares of the single support at which the swing foot reaches its apex and starts its descent
    # (a hold at the apex in between): a late descent keeps the foot high while the hips catch up
    # with a long step, so that the stretched swing leg does not bring the foot down early and short.
    # 0.5 / 0.5: the symmetric swing, up over the first half and down over the second.
    swing_apex_fraction: float = 0.5
    swing_descent_fraction: float = 0.5
    # Soft landing ("apex" profile): the descent reaches swing_landing_height_m above the foothold
    # moving down at swing_landing_speed_mps, then approaches it at that constant speed, so a
    # touchdown a centimetre early or late meets the ground at that speed, not at the descent's
    # peak (with the 0.8 m strides' late 0.12 s descent the heel hit the ground at ~1 m/s).
    # The approach takes at most half the descent. 0: the descent ends at rest at the touchdown
    # time (the paper's quintic).
    swing_landing_speed_mps: float = 0.0
    swing_landing_height_m: float = 0.02
    # A footstep down by at least step_height_change_m holds the apex until this share of the
    # single support (0: swing_descent_fraction), so that the heel has passed the edge of the upper
    # tread before the foot comes down
    swing_step_down_descent_fraction: float = 0.0
    step_height_change_m: float = 0.05
    # A footstep up by at least step_height_change_m lifts the foot straight up over this share
    # of the single support before it moves forward (0: no such lift)
    swing_step_up_lift_fraction: float = 0.0
    # A footstep down: the COM comes down by this share of the drop during that footstep's single support
    # (0: only with the support height, in the double support after the touchdown)
    com_step_down_share: float = 0.0
    heel_strike_pitch_rad: float = 0.10  # landing foot toe-up pitch with heel_toe (II-E 1) [rad]
    # With heel_toe: a footstep lands on its heel only when it lands at least this far ahead of the
    # stance foot (along its heading); a shorter one, such as the final step that brings the feet
    # together, lands flat. A pitched foot arriving lightly loaded slid 5-6 cm on the walks' final
    # steps (0.3 m ahead) while it rolled flat [m]
    heel_strike_min_advance_m: float = 0.5
    heel_toe_margin_m: float = 0.03  # heel/toe CoP cue this far inside the sole edge [m]
    # CoP reference point of a flat stance foot, forward of the sole centre along the foot [m]:
    # the COM then passes further forward over each foot, which shortens the reach the swing leg
    # needs at touchdown (Atlas's COM sits ~8 cm ahead of its hips in the stance). 7.3 cm ahead of
    # the ankle, 2.5 cm ahead of FOOT_SOLE's centre.
    cop_offset_x_m: float = 0.025
    # With heel_toe plans (II-E): the CoP reference u* of the DDP follows the controller's desired CoP
    # of each foot (WalkingPlan.cop_foot_at: heel -> middle after a heel strike, middle -> toe before
    # the toe push-off, the toe during it) instead of the flat-foot cop_offset_x_m, so that the
    # planned COM goes as far forward as the heel-to-toe roll lets it (long steps need the hips
    # over the middle of the feet at touchdown). False: the flat-foot reference also for heel_toe.
    heel_toe_cop_reference: bool = False
    # Foot pitch: "terrain" uses the footstep's own terrain pitch/roll (exact on slopes, flat on
    # stairs); "height_change" is the paper's rule (II, IV-D): 0 roll, pitch from the height change
    # between consecutive footsteps along the heading.
    foot_pitch_source: str = "terrain"
    foot_length_m: float = field(default_factory=lambda: _foot_sole()[0])
    cop_bound_margin_m: float = 0.0  # the DDP's CoP bounds lie this far inside the support polygon [m]
    foot_width_m: float = field(default_factory=lambda: _foot_sole()[1])
    weights: CostWeights = field(default_factory=CostWeights)
    solver: SolverSettings = field(default_factory=SolverSettings)
    limits: FootstepLimits = field(default_factory=FootstepLimits)
    step_adjust: StepAdjustSettings = field(default_factory=StepAdjustSettings)
    recovery_step: RecoveryStepSettings = field(default_factory=RecoveryStepSettings)
    # the gait each footstep plan is walked with, from its footholds (services/planner/gait.py):
    # heel strike and toe-off, double support, COM height, swing profile, horizon
    gait: GaitRules = field(default_factory=GaitRules)

    def __post_init__(self):
        if self.mass_kg <= 0 or self.com_height_m <= 0 or self.dt_s <= 0:
            raise ValueError(f"planner config: mass {self.mass_kg} kg, COM height {self.com_height_m} m"
                             f" and dt {self.dt_s} s must be positive")
        if not 0.0 < self.swing_apex_fraction <= self.swing_descent_fraction < 1.0:
            raise ValueError(f"planner config: need 0 < swing_apex_fraction {self.swing_apex_fraction}"
                             f" <= swing_descent_fraction {self.swing_descent_fraction} < 1")
        if not 0.0 <= self.swing_step_down_descent_fraction < 1.0:
            raise ValueError(f"planner config: swing_step_down_descent_fraction "
                             f"{self.swing_step_down_descent_fraction} must be in [0, 1)")
        if self.swing_landing_speed_mps < 0.0 or self.swing_landing_height_m < 0.0:
            raise ValueError(f"planner config: swing_landing_speed_mps {self.swing_landing_speed_mps} and "
                             f"swing_landing_height_m {self.swing_landing_height_m} must be >= 0")
        if self.horizon_steps < 1:
            raise ValueError(f"planner config: horizon_steps {self.horizon_steps} must be >= 1")
        if self.swing_height_profile not in ("apex", "chord"):
            raise ValueError(f"planner config: swing_height_profile {self.swing_height_profile!r}"
                             " must be 'apex' or 'chord'")
        if self.foot_pitch_source not in ("terrain", "height_change"):
            raise ValueError(f"planner config: foot_pitch_source {self.foot_pitch_source!r}"
                             " must be 'terrain' or 'height_change'")
