"""Typed, frozen configuration of the QP inverse-dynamics controller (paper Sections III, IV).

Task weights (Table I) live apart from gains, contact handling and solver settings.
Every default can be overridden from a JSON file with the same nesting, e.g.

    {"weights": {"w_comdd": 1.0}, "gains": {"kp_com": 40.0}, "solver": {"name": "osqp"}}

Unknown keys, wrong types and out-of-range values are rejected at load time (ConfigError).

Cost convention, as the paper writes it (III-B.5): the blocks are stacked *multiplied by their
weights*, A = [w_cart A_cart; w_comF A_comF; ...], b likewise, and the QP minimises ||A X - b||^2,
so a block's residual enters squared and weighted by w_k^2. (Weighting the squared residual by w_k
instead makes AcomF, 1e-2 * m^2 ~ 300 per (m/s^2)^2, swamp the swing-foot task: measured, the foot
did not lift.) Units below are those of w_k: 1 / (unit of the block's residual).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.common.overrides import ConfigError, merge
from services.common.walking_plan import RecoverySettings, TubeSettings
from services.controller.qp import SOLVERS


@dataclass(frozen=True)
class Weights:
    """QP cost weights. The first twelve are Table I of the paper; the rest are documented additions."""

    w_qdd: float = 1e-1  # joint acceleration tracking (Astate, qdd rows), upper body [1/(rad/s^2)]
    w_comdd: float = 6e-1  # COM acceleration (Acart with Jcom) [1/(m/s^2)]
    w_utorso_wd: float = 1.0  # upper-torso angular acceleration [1/(rad/s^2)]
    w_footdd: float = 1.0  # swing-foot position and orientation acceleration [1/(m/s^2)]
    w_comF: float = 1e-2  # net external force vs m (comdd* + g) (AcomF) [1/N]
    w_comTau: float = 1e-2  # net external torque about the COM vs desired (AcomTau) [1/(N m)]
    w_regF: float = 1e-6  # contact wrench regularisation [1/N]
    w_regTau: float = 1e-6  # joint torque regularisation [1/(N m)]
    w_w: float = 1e-3  # double-support weight distribution (Aw) [1/N]
    w_cop: float = 8e-3  # centre-of-pressure tracking (Acop) [1/(N m)]
    w_Fd: float = 1e-3  # change of contact wrench since the last tick [1/N]
    w_Taud: float = 1e-1  # change of joint torque since the last tick [1/(N m)]
    # --- not in Table I ---
    w_stance_footdd: float = 10.0  # stance foot zero acceleration, the "heavy soft cost" of III-B.1
    w_qdd_legs: float = 1e-2  # leg-joint acceleration regularisation (Table I's 0.1 stalls the COM height)
    w_base_qdd: float = 1e-3  # floating-base acceleration regularisation (keeps H positive definite)
    # joint-limit push-back rows (IV-F), used only near a limit; 0.1: at 1.0 the push-back on the
    # trailing ankle after a toe push-off fought the COM task (0.03-0.06 and 0.2-1.0 measured worse)
    w_joint_limit: float = 0.1

    def squared(self) -> Weights:
        """The weights as they multiply squared residuals (w_k^2), see the module docstring."""
        return Weights(**{f.name: getattr(self, f.name) ** 2 for f in dataclasses.fields(self)})


@dataclass(frozen=True)
class Gains:
    """PD gains that turn references into desired accelerations (IV-B, IV-C), and the command gains."""

    kp_com: float = 30.0  # balance-target COM position gain [1/s^2]
    kd_com: float = 10.0  # balance-target COM velocity gain [1/s]
    kp_torso: float = 60.0  # upper-torso orientation [1/s^2]
    kd_torso: float = 15.0  # [1/s]
    kp_swing: float = 200.0  # swing foot position and orientation on the spline (IV-B) [1/s^2]
    kd_swing: float = 30.0  # [1/s]
    kp_posture: float = 20.0  # upper-body joint posture towards the nominal configuration [1/s^2]
    kp_posture_legs: float = 0.0  # leg joints: the Cartesian tasks place them, posture only damps [1/s^2]
    kd_posture: float = 8.0  # [1/s]
    # desired centroidal angular momentum rate = -kd * k [1/s]; 0.5 (not 2): the QP may use the upper
    # body to decelerate the COM when the stance CoP is already at the toe
    kd_angular_momentum: float = 0.5
    # stance foot: desired acceleration -kd * foot velocity [1/s] (not in the paper: its zero
    # acceleration alone lets a slip or a spin that has started go on)
    kd_stance_foot: float = 30.0
    # which of the stance foot's velocity kd_stance_foot damps: "all" six components, or "slip": the
    # sole's sliding in its own plane and its spin about its normal, not its rocking or pressing
    # (damping all six, the backward walk's stance foot resisted its roll and the walk fell; slip
    # only, both it and the 0.8 m x 0.7 s walk complete: docs/experiments.md, 2026-12-24)
    stance_foot_damping: str = "slip"
    stance_leg_kd: float = 0.0  # explicit stance-leg joint damping in the command (IV-E) [N m s/rad]
    swing_friction_comp: float = 1.0  # dry-friction feedforward on swing-leg joints (not in the paper) [N m]
    # x the model's viscous joint damping, added to the QP's bias forces h (0: off). Measured in the
    # in-process walk: with 1.0 swing feet land flat (toe-up error 0.02 rad, not 0.15) and on time; a
    # 24-step flat walk completes (it fell at step 12-15 with 0) and rough seed 2 walks 44/44 (fell
    # at 5.5 m with 0). The stairs scenario needed a quicker swing lift with it (scenarios.py).
    joint_damping_comp: float = 1.0
    friction_comp_horizon_s: float = 0.05  # direction from the planned velocity v + qdd * this [s]
    friction_comp_vel_eps: float = 0.05  # tanh smoothing of the direction [rad/s]
    # Lift-off blend (not in the paper): the swing spline starts at the foot pose the plan had at its
    # touchdown (flat), but after a toe push-off the foot leaves the ground pitched toe-down and
    # raised about its toe. The pose error measured at lift-off is added to the spline and faded out
    # over this time with a quintic (position, velocity and acceleration consistent), so the PD does
    # not snap the foot flat (measured on 0.8 m steps: the snap drove the swing ankle into its
    # plantar-flexion limit and the QP kicked the COM up at 14 m/s^2) (0: off) [s]
    liftoff_blend_s: float = 0.35
    # Swing-foot orientation weight ramp (not in the paper): over the first this share of a swing the
    # weight of the swing foot's angular rows grows from 0 to w_footdd (linearly in the weight), so
    # that the foot's orientation, which matters at landing, does not compete with the COM and the
    # ankle's joint-limit push-back after a toe push-off, when the trailing shank is steeply
    # inclined and a flat foot is beyond the ankle's range (0: off) [-]
    swing_orientation_ramp: float = 0.5
    # Swing ankle hold (not in the paper): while a swing foot's ankle pitch is within this of its
    # dorsiflexion limit, its orientation target is the foot's measured orientation (the rate and
    # acceleration references stay), so that the swing's flat-foot target does not drive the ankle
    # into its stop. Lifting off a lower stair tread with the body ahead, the ankle reached the stop
    # at every lift-off and the stance force hit its cap (docs/experiments.md, 2026-12-24) (0: off) [rad]
    swing_ankle_hold_rad: float = 0.0
    toe_off_pitch_acc: float = 20.0  # toe push-off: desired foot pitch acceleration (II-E.2) [rad/s^2]
    joint_limit_gain: float = 10.0  # the 10 of qdd* = -10 tan(pi (s - 0.5)) (IV-F) [rad/s^2]
    joint_limit_margin: float = 0.05  # push-back active when s < margin or s > 1 - margin [-]
    joint_limit_max_acc: float = 200.0  # clip of the push-back acceleration [rad/s^2]
    # The knees' lower limit as the push-back sees it (not in the paper): a straight knee is a
    # singular leg, so the push-back may start before the mechanical stop (0: the stop); at the stop
    # the stance knee snapped straight late in long single supports and the COM vaulted 5 cm [rad]
    knee_soft_limit_rad: float = 0.3

    def __post_init__(self):
        if self.stance_foot_damping not in ("all", "slip"):
            raise ValueError(f"gains.stance_foot_damping {self.stance_foot_damping!r}: 'all' or 'slip'")


@dataclass(frozen=True)
class ContactConfig:
    """Contact model and switching (III-C, IV-D, II-E)."""

    # Friction of each sole corner: a square polygon with its vertices on the sole's axes at mu,
    # inside the sim's 0.8 cone; the foot's wrench cone is the four corners' (tasks.contact_wrench_cone) [-]
    mu: float = 0.7
    fz_min: float = 5.0  # minimum normal force of a foot in contact [N]
    fz_max_factor: float = 2.5  # upper bound on a foot's Fz as a multiple of m g [-]
    cop_margin_m: float = 0.01  # support polygon shrunk by this from the sole edges [m]
    touchdown_fz: float = 60.0  # measured Fz that confirms a touchdown [N]
    liftoff_fz: float = 20.0  # measured Fz below which a scheduled lift-off is complete [N]
    ramp_s: float = 0.04  # a new contact's Fz upper bound ramps from fz_min to full over this [s]
    liftoff_ramp_s: float = 0.03  # before a lift-off the Fz upper bound ramps down over this [s]
    early_touchdown_fraction: float = 0.6  # force accepted as an early touchdown after this swing share
    late_touchdown_timeout_s: float = 0.3  # a late foot keeps reaching down at most this long [s]
    # downward sole velocity while reaching for a late contact: a heel strike 1 cm high at the end of
    # a fast swing must land within the 0.1 s double support (at 0.1 m/s `fast` fell so) [m/s]
    late_reach_velocity: float = 0.3
    landing_release_fz: float = 150.0  # landing-foot orientation tracking released above this Fz [N]
    # heel strike: desired CoP moves heel -> middle over this [s]; 0.05: the foot rolls flat ~40 ms
    # after the heel touches, and a longer heel support rocked it back onto its heel
    heel_to_mid_s: float = 0.05
    foot_settle_s: float = 0.15  # landing foot: angular rows of the stance task off at most this [s]
    # Toe push-off (II-E 2): False commands toe_off_pitch_acc about the toe (the paper's rule); True
    # drops the pitch row of the trailing foot's angular task (the paper's "more elegant approach":
    # the QP chooses the pitch) with the reference point and desired CoP at the toe.
    toe_off_free_pitch: bool = True
    # Toe push-off support (III-C, II-E 2): the CoP of such a foot is kept within this
    # much of the toe edge, so the QP's wrench is one the foot can exert while it rotates about
    # its toe (0: the whole sole) [m].
    toe_support_length_m: float = 0.03
    # Toe push-off support, across the sole (II-E 2): the CoP of such a foot within this much of the
    # sole's centre line (0: the whole width). A foot pivoting on its toe edge touches along that
    # edge only, and the yaw moment it can hold about its CoP shrinks to nothing at the edge's ends:
    # with the CoP at the toe's inner corner, the fast strides' trailing foot spun 7 deg at toe-off.
    # Off by default: at 0.04 `fast`'s spin drops to 1.3 deg, but two of its footholds land 6 cm
    # long and the 0.6 s strides fall on more noise seeds (docs/experiments.md, 2026-12-25) [m]
    toe_support_half_width_m: float = 0.0
    # Heel-strike support (III-C, II-E 1): for heel_to_mid_s after a heel-strike touchdown the foot's
    # heel point is held with its pitch free and the CoP kept within this much of the heel edge,
    # instead of the CoP cue moving heel -> middle over the whole sole (0: off). Measured on 0.8 m
    # steps: with the whole sole allowed, the QP planned a wrench the heel edge cannot exert, the sim's
    # contact force fell to zero within 60 ms of the touchdown and the foot was flung 7 cm forward [m]
    heel_support_length_m: float = 0.04
    # True: while a foot pitches on its toe or heel strip, its contact wrench cone is that strip's
    # (the rectangle the strip's CoP bounds span, grown by cop_margin_m to the sole's edge), so the QP
    # asks the strip for no more yaw moment and friction than it can exert; False: the whole sole's.
    # Off by default: it halves the long, fast strides' toe-off spin, but at the edge of the gait
    # sweep (0.7-0.8 m x 0.6 s) it falls on other noise seeds (docs/experiments.md, 2026-12-25).
    strip_wrench_cone: bool = False


@dataclass(frozen=True)
class SolverConfig:
    """Solver settings (kept apart from task weights)."""

    name: str = "daqp"  # a key of services.controller.qp.SOLVERS
    form: str = "reduced"  # reduced (tau eliminated) | full ([qdd, tau, F])
    eps_abs: float = 1e-9  # OSQP / proxsuite absolute tolerance
    eps_rel: float = 1e-9  # OSQP / proxsuite relative tolerance
    max_iter: int = 20000  # iterative solvers' iteration limit
    warm_start: bool = True
    check_residual: float = 1e-6  # equations-of-motion residual (relative) above which -> fallback
    # Reduced form only: build the QP with the compiled kernel (kernels.build_reduced); optionally
    # try the equality-only KKT solve first (the back-end above then solves only the ticks where an
    # inequality binds, about 1 in 10 on a flat walk). Off by default: the same optimum to 2e-10 N m,
    # but rough seed 1 fell at its 41st-42nd of 45 footsteps with it, twice (docs/experiments.md).
    compiled: bool = True
    equality_fast_path: bool = False
    equality_fast_path_tol: float = 1e-9  # relative inequality slack accepted from the KKT solution
    # After a tick where an inequality bound, the next ticks go straight to the back-end (ticks that
    # need it come in runs of ~150 on a walk); the KKT solve is tried again every this many ticks.
    equality_fast_path_retry_ticks: int = 16


@dataclass(frozen=True)
class DisturbanceSettings:
    """The unmodelled wrench observer (disturbance.MomentumObserver): its estimate enters the
    equation of motion as an external wrench about the COM, so the QP's contact forces make up for a
    model that is off (masses, COMs, a payload). Off: the paper's controller."""

    enabled: bool = False
    # K_o [1/s]: the estimate follows a step in the error with this rate (3 and 5 measured:
    # docs/experiments.md, 2026-12-25, late afternoon)
    bandwidth: float = 3.0
    max_force_n: float = 400.0  # |f_hat| bound [N] (a 40 kg error)
    max_moment_nm: float = 80.0  # |n_hat| bound [N m] (a 173 kg robot's COM 4.7 cm off)
    # A landing's impact changes the momentum by more than the QP's ramped-in wrench explains: the
    # estimate is held (and its integration restarted) from this share of a swing until
    # hold_after_touchdown_s after the touchdown, so that the impulse is not taken for a lasting force.
    hold_from_swing_progress: float = 0.9
    hold_after_touchdown_s: float = 0.05


@dataclass(frozen=True)
class ControllerConfig:
    weights: Weights = field(default_factory=Weights)
    gains: Gains = field(default_factory=Gains)
    contact: ContactConfig = field(default_factory=ContactConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    # ask the planner for a replan in single support when the COM leaves its plan's tube (issue 17):
    # CONTROLLER_STATUS.replan_request, and in lockstep this node waits for that plan
    tube_replan: TubeSettings = field(default_factory=TubeSettings)
    # standing (walk mode, no plan in force): ask the planner for a recovery step when the capture
    # point leaves the feet's support polygon (the same CONTROLLER_STATUS.replan_request)
    recovery: RecoverySettings = field(default_factory=RecoverySettings)
    disturbance: DisturbanceSettings = field(default_factory=DisturbanceSettings)
    dt: float = 1e-3  # control period [s]
    # Delay compensation (not in the paper): the QP is solved for the state predicted this many ticks
    # ahead of the sample it answers (the ticks until the sim applies its command), from the measured
    # state and the last solution's qdd*. None: 0 in lockstep (the command is applied at the tick it
    # answers), REALTIME_PREDICT_TICKS in real time (`resolve_predict_ticks`).
    predict_ticks: float | None = None
    fallback_kd: float = 5.0  # fallback command: joint damping [N m s/rad] on top of gravity compensation

    def replace(self, **sections: dict[str, Any]) -> ControllerConfig:
        """A copy with some fields of some sections replaced: cfg.replace(solver={"name": "osqp"})."""
        return merge(self, sections)

    def validate(self) -> ControllerConfig:
        for sec in (self.weights, self.gains, self.contact, self.solver, self.tube_replan, self.recovery,
                    self.disturbance):
            for f in dataclasses.fields(sec):
                val = getattr(sec, f.name)
                if isinstance(val, float) and not val >= 0.0:
                    raise ConfigError(f"{type(sec).__name__}.{f.name} = {val}: must be a finite number >= 0")
        if self.solver.name not in SOLVERS:
            raise ConfigError(f"solver.name = {self.solver.name!r}: expected one of {', '.join(SOLVERS)}")
        if self.solver.form not in ("reduced", "full"):
            raise ConfigError(f"solver.form = {self.solver.form!r}: expected reduced|full")
        if self.solver.equality_fast_path_retry_ticks < 1:
            raise ConfigError(f"solver.equality_fast_path_retry_ticks = "
                              f"{self.solver.equality_fast_path_retry_ticks}: expected >= 1")
        if self.predict_ticks is not None and not 0.0 <= self.predict_ticks <= MAX_PREDICT_TICKS:
            raise ConfigError(f"predict_ticks = {self.predict_ticks}: expected null or a number of ticks "
                              f"in [0, {MAX_PREDICT_TICKS}]")
        if not 0.0 < self.dt <= 0.01:
            raise ConfigError(f"dt = {self.dt}: expected (0, 0.01] s")
        if not 0.0 <= self.gains.joint_limit_margin < 0.5:
            raise ConfigError("gains.joint_limit_margin must be in [0, 0.5)")
        return self


# Real time: the sim applies the answer to tick k at step k + 1 at the earliest (its pacing), and the
# sensors -> estimator -> controller chain's median latency on this 2-core machine is 1.6-1.7 ms, so
# a command is applied about two ticks after its sample (docs/experiments.md, 2026-12-21).
REALTIME_PREDICT_TICKS = 2.0
MAX_PREDICT_TICKS = 20.0


def resolve_predict_ticks(cfg: ControllerConfig, realtime: bool) -> ControllerConfig:
    """cfg with predict_ticks set: as given, else 0 in lockstep and REALTIME_PREDICT_TICKS in real time."""
    if cfg.predict_ticks is not None:
        return cfg
    return dataclasses.replace(cfg, predict_ticks=REALTIME_PREDICT_TICKS if realtime else 0.0)


def load_config(path: str | Path | None = None, **sections: dict[str, Any]) -> ControllerConfig:
    """Table I defaults, overridden by the JSON file at `path` (if given), then by `sections`."""
    cfg = ControllerConfig()
    if path is not None:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ConfigError(f"controller config {path}: {e}") from e
        try:
            cfg = merge(cfg, data)
        except ConfigError as e:
            raise ConfigError(f"controller config {path}: {e}") from None
    if sections:
        cfg = merge(cfg, sections)
    return cfg.validate()
