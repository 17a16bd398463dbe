"""In-process lockstep walk: AtlasSim + QP controller core + DDP planner core in ONE process.

A development and test harness (no LCM): the same cores as the services, called in the order the
lockstep protocol of docs/CONTRACTS.md gives them, so a walk can be debugged, profiled and plotted
quickly. The scenario command runs the real multi-process stack; this is its fast twin.

    python -m services.scenario.inproc --steps 4 --step-length 0.4 [--terrain stairs] [--png out.png]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field

import numpy as np

from services.common import atlas_model
from services.common.state import RobotState
from services.common.status import PLAN_OK, QP_OK


@dataclass
class WalkResult:
    t: list = field(default_factory=list)
    com: list = field(default_factory=list)
    com_desired: list = field(default_factory=list)
    feet: list = field(default_factory=list)
    feet_quat: list = field(default_factory=list)
    swing_desired: list = field(default_factory=list)
    support: list = field(default_factory=list)
    contact: list = field(default_factory=list)
    touchdowns: list = field(default_factory=list)  # (t, foot, p_world_sole)
    fell: bool = False
    fell_t: float | None = None
    plans: int = 0
    fallbacks: int = 0
    qp_failures: int = 0
    wall_s: float = 0.0
    est_pos_err: list = field(default_factory=list)  # estimated - true pelvis position [m]
    est_vel_err: list = field(default_factory=list)  # estimated - true pelvis velocity (v[:3]) [m/s]


def run_walk(steps, period_s=0.8, double_support_s=0.15, heel_toe=False, terrain="flat", terrain_opts=None,
             duration_s=None, start_s=0.5, seed=0, noise=False, pushes=(), controller_config=None,
             progress=False, stop_on_fall=True, com_height_m=None, planner_config=None,
             cop_offset_x_m=None, record=None, torso_pitch=0.0, state_source="ground_truth",
             swing_height_profile=None, estimator_overrides=None,
             command_delay_ticks=0) -> WalkResult:  # fmt: skip
    """record: optional callable record(sensors, ground_truth) called once per tick with the sim's
    sensor sample (noise as configured) and ground truth of that tick, before the step (the
    estimator tests record walking logs with it).

    state_source "estimated": the estimator core runs on each tick's sensor sample (the sensor
    channel only, as the service does) and the controller and planner get its state instead of
    ground truth, the planner's COM and soles by pinocchio as in the planner node; the result
    then also holds the estimator's position / velocity errors (est_pos_err, est_vel_err).

    command_delay_ticks: the step of tick k applies the command computed from tick k - d (the sim's
    real-time pacing, sim --realtime-delay-ticks), reproduced deterministically here."""
    from services.controller.core import Controller
    from services.planner.config import PlannerConfig
    from services.planner.core import ComFeetState, FootstepPlan, Planner
    from services.planner.core import Footstep as PFootstep
    from sim.core import AtlasSim, JointCommand, NoiseConfig, Push, SimConfig

    cfg = SimConfig(terrain=terrain, terrain_opts=terrain_opts or {}, seed=seed,
                    noise=NoiseConfig() if noise else NoiseConfig.off(),
                    pushes=tuple(Push.parse(p) if isinstance(p, str) else p for p in pushes))  # fmt: skip
    sim = AtlasSim(cfg)
    sim.reset()
    ctrl = Controller(controller_config) if controller_config is not None else Controller()
    kw = {"mass_kg": atlas_model.total_mass()}
    if com_height_m is not None:
        kw["com_height_m"] = com_height_m
    if cop_offset_x_m is not None:
        kw["cop_offset_x_m"] = cop_offset_x_m
    if swing_height_profile is not None:
        kw["swing_height_profile"] = swing_height_profile
    planner = Planner(planner_config or PlannerConfig(**kw))
    fplan = FootstepPlan(
        tuple(PFootstep(s.foot, (s.x, s.y, s.z), s.yaw, s.pitch, s.roll) for s in steps),
        period_s, double_support_s, torso_pitch, heel_toe, 1, int(start_s * 1e6),
    )  # fmt: skip
    duration_s = duration_s or (start_s + 0.8 + len(steps) * period_s + 2.0)
    res = WalkResult()
    if state_source not in ("ground_truth", "estimated"):
        raise ValueError(f"state_source {state_source!r}: expected ground_truth or estimated")
    est = adapter = None
    if state_source == "estimated":
        from services.estimator.core import Estimator, estimator_config
        from services.planner.node import PinocchioStateAdapter

        gt0 = sim.ground_truth()
        est = Estimator(estimator_config(initial_x=float(gt0.q[0]), initial_y=float(gt0.q[1]),
                                         **(estimator_overrides or {})))
        adapter = PinocchioStateAdapter()
    plan = None
    next_step = 0
    replan = 0
    t_wall = time.monotonic()
    n_ticks = int(round(duration_s / cfg.dt_s))
    delayed: list = []  # commands not yet applied (command_delay_ticks)
    for k in range(n_ticks):
        gt = sim.ground_truth()
        if record is not None:
            record(sim.sensors(), gt)
        if est is None:
            st = RobotState(gt.utime, gt.tick, gt.q, gt.v, gt.foot_contact.copy(),
                            gt.wrench_world_foot[:, 2].copy(), "ground_truth")  # fmt: skip
            cfs = ComFeetState(gt.utime, np.concatenate([gt.p_world_com, gt.v_world_com]), gt.p_world_foot,
                               gt.quat_world_foot)  # fmt: skip
        else:
            st, _ = est.step(sim.sensors())
            if st is None:
                raise RuntimeError(f"estimator gave no state at tick {gt.tick}")
            cfs = adapter(st)
            res.est_pos_err.append(np.asarray(st.q[:3]) - gt.q[:3])
            res.est_vel_err.append(np.asarray(st.v[:3]) - gt.v[:3])
        if plan is None and gt.utime >= fplan.utime:
            replan += 1
            r = planner.plan(fplan, 0, cfs, True, None, replan)
            if r.plan.status != PLAN_OK:
                raise RuntimeError(f"planner refused the footsteps: {r.plan.status_reason}")
            plan = r.plan
            res.plans += 1
        cmd, status = ctrl.step(st, plan if plan is not None else None)
        if status.qp_status != QP_OK:
            res.qp_failures += 1
        if status.touchdown_foot >= 0 and plan is not None:
            res.touchdowns.append((gt.t if hasattr(gt, "t") else gt.utime * 1e-6, status.touchdown_foot,
                                   gt.p_world_foot[status.touchdown_foot].copy()))  # fmt: skip
            if next_step < len(fplan.steps) and fplan.steps[next_step].foot == status.touchdown_foot:
                next_step += 1
                if next_step < len(fplan.steps):
                    replan += 1
                    r = planner.plan(fplan, next_step, cfs, False, plan, replan)
                    if r.plan.status == PLAN_OK:
                        plan = r.plan
                        res.plans += 1
        delayed.append(JointCommand(cmd.tau, cmd.kp, cmd.kd, cmd.q_d, cmd.v_d, sensor_tick=gt.tick))
        sim.set_command(delayed.pop(0) if len(delayed) > command_delay_ticks else delayed[0])
        sim.step()
        res.t.append(gt.utime * 1e-6)
        res.com.append(gt.p_world_com.copy())
        res.com_desired.append(np.asarray(status.p_world_com_desired, dtype=float).copy())
        res.feet.append(gt.p_world_foot.copy())
        res.feet_quat.append(gt.quat_world_foot.copy())
        res.swing_desired.append(np.asarray(status.p_world_swing_desired, dtype=float).copy())
        res.support.append(status.support)
        res.contact.append(gt.foot_contact.copy())
        if gt.fell and not res.fell:
            res.fell, res.fell_t = True, gt.utime * 1e-6
            if stop_on_fall:
                break
        if progress and k % 1000 == 0:
            print(
                f"t={gt.utime * 1e-6:5.2f} s  com {np.round(gt.p_world_com, 3)}  support {status.support}  "
                f"touchdowns {len(res.touchdowns)}  wall {time.monotonic() - t_wall:5.1f} s",
                flush=True,
            )
    res.fallbacks = ctrl.fallback_count
    res.wall_s = time.monotonic() - t_wall
    sim.close()
    return res


def plot(res: WalkResult, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(res.t)
    com, comd = np.asarray(res.com), np.asarray(res.com_desired)
    feet, swd = np.asarray(res.feet), np.asarray(res.swing_desired)
    fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    for i, lab in enumerate("xyz"):
        ax[i].plot(t, com[:, i], "b", label="com")
        ax[i].plot(t, comd[:, i], "b--", label="com desired")
        ax[i].plot(t, feet[:, 0, i], "r", label="left")
        ax[i].plot(t, feet[:, 1, i], "g", label="right")
        ax[i].plot(t, swd[:, i], "k:", label="swing desired")
        ax[i].set_ylabel(lab)
        ax[i].grid(alpha=0.3)
    ax[0].legend(fontsize=7, ncol=5)
    ax[3].plot(t, res.support, label="support (0 ds, 1 left, 2 right)")
    ax[3].plot(t, np.asarray(res.contact)[:, 0] * 0.9, "r", label="left contact")
    ax[3].plot(t, np.asarray(res.contact)[:, 1] * 0.8, "g", label="right contact")
    ax[3].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _overrides(args, extra: dict) -> dict:
    """Apply --controller-set / --planner-set on top of the configs chosen so far, parsed as the
    services parse their --set options (services/common/overrides.py)."""

    from services.common.overrides import merge, parse_sets
    from services.controller.config import ControllerConfig
    from services.planner.config import PlannerConfig

    out = {}
    if args.controller_set:
        base = extra.get("controller_config") or ControllerConfig()
        out["controller_config"] = merge(base, parse_sets(args.controller_set, "--controller-set")).validate()
    if args.planner_set:
        pc = extra.get("planner_config") or PlannerConfig(mass_kg=atlas_model.total_mass())
        out["planner_config"] = merge(pc, parse_sets(args.planner_set, "--planner-set"))
    return out


def main(argv=None) -> int:
    from services.common.terrain import make_terrain
    from services.footsteps import astar
    from services.footsteps.core import curved, straight

    ap = argparse.ArgumentParser(prog="python -m services.scenario.inproc", description=__doc__)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--step-length", type=float, default=0.4)
    ap.add_argument("--step-width", type=float, default=0.22)
    ap.add_argument("--yaw-per-step", type=float, default=0.0,
                    help="a curved path turning this much a step [rad]")
    ap.add_argument("--period", type=float, default=0.8)
    ap.add_argument("--double-support", type=float, default=None,
                    help="[s] (default 0.15, with --long-step-options the long steps' value)")
    ap.add_argument("--first-step", type=float, default=None,
                    help="flat walks: first footstep this far ahead of the other [m] (default: half a step)")
    ap.add_argument("--final-advance", type=float, default=0.0,
                    help="flat walks: the last footstep this far ahead of the leading foot [m]")
    ap.add_argument("--heel-toe", action="store_true")
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--goal-x", type=float, default=None)
    ap.add_argument("--push", action="append", default=[])
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--png", default=None)
    ap.add_argument("--com-height", type=float, default=None, help="planner COM height above the soles [m]")
    ap.add_argument("--torso-pitch", type=float, default=0.0, help="[rad], forward positive")
    ap.add_argument("--reach", type=float, default=None, help="A* max forward step [m]")
    ap.add_argument("--swing-height-profile", choices=("apex", "chord"), default=None,
                    help="planner swing-foot height profile (PlannerConfig.swing_height_profile)")
    ap.add_argument("--cop-offset", type=float, default=None, help="planner CoP offset along the foot [m]")
    ap.add_argument("--state", default="ground_truth", choices=["ground_truth", "estimated"])
    ap.add_argument("--noise", action="store_true", help="sensor noise on (as the scenario's default)")
    ap.add_argument("--seed", type=int, default=0, help="sim seed (sensor noise)")
    ap.add_argument("--command-delay-ticks", type=int, default=0,
                    help="apply each command this many ticks late (the sim's real-time pacing uses 1)")
    ap.add_argument("--long-step-options", action="store_true",
                    help="the planner / controller options and double support of the long_steps and fast"
                         " scenarios (scenarios.LONG_STEP_*); implies --heel-toe")
    ap.add_argument("--controller-set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="controller config override (value as JSON), e.g. weights.w_joint_limit=0.3")
    ap.add_argument("--estimator-set", action="append", default=[], metavar="[SECTION.]FIELD=VALUE",
                    help="estimator config override (value as JSON), e.g. anchor_at_cop=true")
    ap.add_argument("--planner-set", action="append", default=[], metavar="[SECTION.]FIELD=VALUE",
                    help="planner config override (value as JSON), e.g. swing_clearance_m=0.12")
    args = ap.parse_args(argv)
    import pinocchio as pin

    from services.common import pin_model

    model = pin_model.load_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, atlas_model.nominal_configuration())
    left, right = (tuple(data.oMf[f].translation[:2]) for f in pin_model.sole_frame_ids())
    opts = {}
    if args.terrain == "flat" and args.yaw_per_step:
        steps = curved(args.steps, args.step_length, args.yaw_per_step, args.step_width, start_x=left[0])
    elif args.terrain == "flat":
        steps = straight(args.steps, args.step_length, args.step_width, start_x=left[0],
                         final_advance=args.final_advance, first_step=args.first_step)
    else:
        opts = {"stairs": {"height": 0.2, "run": 0.4, "count": 5}, "slope": {"angle": 0.4}}.get(
            args.terrain, {}
        )
        cfg = astar.AStarConfig(**({"reach": args.reach} if args.reach else {}))
        steps = astar.plan_footsteps(
            make_terrain(args.terrain, **opts), left, right, goal_x=args.goal_x or 2.8, cfg=cfg
        )
        steps = steps[: args.steps]
    extra = {}
    if args.long_step_options:
        from services.controller.config import load_config
        from services.planner.config import PlannerConfig
        from services.scenario import scenarios as sc

        extra = {"planner_config": PlannerConfig(mass_kg=atlas_model.total_mass(), **sc.LONG_STEP_PLANNER),
                 "controller_config": load_config(**sc.LONG_STEP_CONTROLLER),
                 "estimator_overrides": dict(sc.LONG_STEP_ESTIMATOR)}
        if args.double_support is None:
            args.double_support = sc.LONG_STEP_DOUBLE_SUPPORT_S
        args.heel_toe = True
    if args.controller_set or args.planner_set:
        extra.update(_overrides(args, extra))
    if args.estimator_set:
        from services.common.overrides import deep_update, parse_sets

        extra["estimator_overrides"] = deep_update(extra.get("estimator_overrides", {}),
                                                   parse_sets(args.estimator_set, "--estimator-set"))
    if args.double_support is None:
        args.double_support = 0.15
    res = run_walk(steps, args.period, args.double_support, args.heel_toe, args.terrain, opts, args.duration,
                   pushes=args.push, progress=True, com_height_m=args.com_height,
                   cop_offset_x_m=args.cop_offset, torso_pitch=args.torso_pitch, state_source=args.state,
                   noise=args.noise, seed=args.seed, swing_height_profile=args.swing_height_profile,
                   command_delay_ticks=args.command_delay_ticks,
                   **extra)  # fmt: skip
    print(
        f"fell={res.fell} at {res.fell_t}  touchdowns={len(res.touchdowns)}/{len(steps)}  plans={res.plans}  "
        f"fallbacks={res.fallbacks}  qp_failures={res.qp_failures}  wall {res.wall_s:.1f} s"
    )
    if res.est_pos_err:
        e, ev = np.asarray(res.est_pos_err), np.asarray(res.est_vel_err)
        print(f"estimator: pos RMSE xy {np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1))):.4f} m, "
              f"z {np.sqrt(np.mean(e[:, 2] ** 2)):.4f} m, max |e| {np.abs(e).max():.4f} m, "
              f"vel RMSE {np.sqrt(np.mean(np.sum(ev**2, 1))):.4f} m/s")
    for (t, f, p), s in zip(res.touchdowns, steps, strict=False):
        print(
            f"  t={t:5.2f} foot {f} at {np.round(p, 3)}  planned foot {s.foot} at {np.round(s.p, 3)}  "
            f"err {np.linalg.norm(p[:2] - s.p[:2]):.3f} m"
        )
    if args.png:
        plot(res, args.png)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
