"""In-process lockstep walk: AtlasSim + QP controller core + DDP planner core in ONE process.

A development and test harness (no LCM): the same cores as the services, called in the order the
lockstep protocol of docs/CONTRACTS.md gives them (the planner's WalkSession, as in the planner
node), so a walk can be debugged, profiled and plotted quickly. The scenario command runs the real
multi-process stack; this is its fast twin. `run_walk` takes an `InprocWalk`; the configs are
overrides as the scenario registry holds them, `--planner-set` etc. on the command line.

    python -m services.scenario.inproc --steps 4 --step-length 0.4 [--terrain stairs] [--png out.png]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field

import numpy as np

from services.common import atlas_model
from services.common.overrides import ConfigError, add_service_set_arguments, deep_update, parse_sets
from services.common.state import RobotState
from services.common.status import QP_OK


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
    tube_replans: int = 0  # of them in single support, the COM out of its tube
    fallbacks: int = 0
    qp_failures: int = 0
    wall_s: float = 0.0
    est_pos_err: list = field(default_factory=list)  # estimated - true pelvis position [m]
    est_vel_err: list = field(default_factory=list)  # estimated - true pelvis velocity (v[:3]) [m/s]


@dataclass(frozen=True)
class LatencyModel:
    """State-to-command latency of the real-time stack, as a seeded random process: log-normal with
    median `median_ms` and log-std `sigma`, AR(1) in log space with lag-1 correlation `rho` (the
    latencies of neighbouring ticks are correlated: a slow millisecond slows the next ones too).
    Defaults: the logged ATLAS_SENSORS -> ATLAS_COMMAND latencies of `run-sim --realtime` and
    `fast --realtime` on this 2-core machine (2026-12-21: median 1.6-1.7 ms, log-std 0.33-0.36,
    lag-1 correlation 0.57-0.58; 0.5-0.8 % of them over 5 ms)."""

    median_ms: float = 1.65
    sigma: float = 0.35
    rho: float = 0.57
    seed: int = 0

    def ticks(self, n: int, dt_s: float = 1e-3) -> np.ndarray:
        """(n,) latencies rounded up to whole ticks [ticks], >= 1."""
        rng = np.random.default_rng(self.seed)
        e = rng.standard_normal(n)
        z = np.empty(n)
        z[0] = e[0]
        c = math.sqrt(1.0 - self.rho * self.rho)
        for k in range(1, n):
            z[k] = self.rho * z[k - 1] + c * e[k]
        lat_s = self.median_ms * 1e-3 * np.exp(self.sigma * z)
        return np.maximum(1, np.ceil(lat_s / dt_s - 1e-9)).astype(int)

    @staticmethod
    def parse(text: str) -> LatencyModel:
        """"MEDIAN_MS[,SIGMA[,RHO[,SEED]]]" -> LatencyModel; "rt" the defaults."""
        if text == "rt":
            return LatencyModel()
        vals = [float(x) for x in text.split(",")]
        if not 1 <= len(vals) <= 4:
            raise ValueError(f"latency {text!r}: expected MEDIAN_MS[,SIGMA[,RHO[,SEED]]] or rt")
        names = ("median_ms", "sigma", "rho", "seed")
        kw = {n: (int(v) if n == "seed" else v) for n, v in zip(names, vals, strict=False)}
        return LatencyModel(**kw)


@dataclass
class InprocWalk:
    """One in-process walk: footsteps and their timing, the world, and the configs as overrides in
    the form the scenario registry holds them (services/scenario/scenarios.py)."""

    steps: list  # footsteps (services.footsteps.core.Footstep)
    period_s: float = 0.8
    double_support_s: float = 0.0  # 0: the planner's gait rules choose it (services/planner/gait.py)
    heel_toe: bool = False  # True: heel strike and toe-off whatever the rules say
    torso_pitch: float = 0.0  # [rad], forward positive
    terrain: str = "flat"
    terrain_opts: dict = field(default_factory=dict)
    duration_s: float | None = None  # None: the walk plus 2.8 s
    start_s: float = 0.5  # the footstep plan's start time (FOOTSTEP_PLAN.utime) [s]
    seed: int = 0
    noise: bool = False
    pushes: tuple = ()  # sim.core.Push or its "T:FX,FY,FZ:DURATION" text
    # "estimated": the estimator core runs on each tick's sensor sample (the sensor channel only, as
    # the service does) and the controller and planner get its state, the planner's COM and soles by
    # pinocchio as in the planner node; the result then also holds the estimator's errors
    state_source: str = "ground_truth"
    # the step of tick k applies the command computed from tick k - d (the sim's real-time pacing,
    # sim --realtime-delay-ticks), reproduced deterministically here
    command_delay_ticks: int = 0
    # the real-time chain's latency on top of that delay (LatencyModel): each command arrives
    # max(command_delay_ticks, ceil(latency)) ticks after its sensor sample; a step without a newer
    # arrival holds the last command, as the sim does in real time
    command_latency: LatencyModel | None = None
    # the planner's answer time in real time: a plan computed at a touchdown (or a tube / recovery
    # request) reaches the controller this long after it [s of sim time]; 0: in the same tick, as in
    # lockstep, where the controller waits for it
    plan_latency_s: float = 0.0
    stop_on_fall: bool = True
    joint_friction_model: str = "regularized"  # the sim's (SimConfig.joint_friction_model)
    # the simulated robot's masses, COMs and torso payload off by this seed's draw (sim --model-error),
    # while the controller, planner and estimator keep the nominal model; None: the exact model
    model_error: int | None = None
    planner: dict = field(default_factory=dict)  # PlannerConfig overrides (over the model's total mass)
    controller: dict = field(default_factory=dict)  # ControllerConfig overrides
    estimator: dict = field(default_factory=dict)  # EstimatorConfig overrides


def run_walk(walk: InprocWalk, record=None, progress: bool = False) -> WalkResult:
    """Walk `walk` in lockstep: the planner's WalkSession (services/planner/session.py) plans at the
    start and replans at the touchdowns the controller reports, in the tick they happen.

    record: optional callable record(sensors, ground_truth) called once per tick with the sim's
    sensor sample (noise as configured) and ground truth of that tick, before the step (the
    estimator tests record walking logs with it)."""
    from services.common.overrides import merge
    from services.controller.config import load_config, resolve_predict_ticks
    from services.controller.core import Controller
    from services.planner.config import PlannerConfig
    from services.planner.core import ComFeetState, FootstepPlan, Planner
    from services.planner.core import Footstep as PFootstep
    from services.planner.session import WalkSession
    from sim.core import AtlasSim, JointCommand, NoiseConfig, Push, SimConfig

    pushes = tuple(Push.parse(p) if isinstance(p, str) else p for p in walk.pushes)
    model_error = None if walk.model_error is None else atlas_model.ModelError(walk.model_error)
    cfg = SimConfig(terrain=walk.terrain, terrain_opts=walk.terrain_opts or {}, seed=walk.seed,
                    noise=NoiseConfig() if walk.noise else NoiseConfig.off(), pushes=pushes,
                    joint_friction_model=walk.joint_friction_model,
                    model_error=model_error)
    sim = AtlasSim(cfg)
    sim.reset()
    # with a latency model the controller compensates as in real time (unless the config says)
    ctrl = Controller(resolve_predict_ticks(load_config(**walk.controller), walk.command_latency is not None))
    planner = Planner(merge(PlannerConfig(mass_kg=atlas_model.total_mass()), walk.planner))
    steps = walk.steps
    fplan = FootstepPlan(
        tuple(PFootstep(s.foot, (s.x, s.y, s.z), s.yaw, s.pitch, s.roll) for s in steps),
        walk.period_s, walk.double_support_s, walk.torso_pitch, walk.heel_toe, 1, int(walk.start_s * 1e6),
    )  # fmt: skip
    duration_s = walk.duration_s or (walk.start_s + 0.8 + len(steps) * walk.period_s + 2.0)
    res = WalkResult()
    if walk.state_source not in ("ground_truth", "estimated"):
        raise ValueError(f"state_source {walk.state_source!r}: expected ground_truth or estimated")
    est = adapter = None
    if walk.state_source == "estimated":
        from services.estimator.core import Estimator, estimator_config
        from services.planner.node import PinocchioStateAdapter

        # started as the estimator service starts (pelvis x, y = 0, where the sim puts the robot), so
        # the twin's estimates are the stack's to the last bit
        est = Estimator(estimator_config(**walk.estimator))
        adapter = PinocchioStateAdapter()
    session = WalkSession(planner)  # as the planner node
    session.pending = fplan
    t_wall = time.monotonic()
    n_ticks = int(round(duration_s / cfg.dt_s))
    delayed: list = []  # commands not yet applied (command_delay_ticks)
    in_flight: list = []  # (arrival step, command), ascending sensor tick (command_latency)
    lat_ticks = walk.command_latency.ticks(n_ticks, cfg.dt_s) if walk.command_latency is not None else None
    plan_lag = int(round(walk.plan_latency_s / cfg.dt_s))
    plans_in_flight: list = []  # (arrival tick, plan) (plan_latency_s)
    ctrl_plan = None  # the plan the controller walks: session.last_good, plan_lag ticks late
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
        if plan_lag == 0:
            ctrl_plan = session.last_good
        else:
            while plans_in_flight and plans_in_flight[0][0] <= k:
                ctrl_plan = plans_in_flight.pop(0)[1]
        cmd, status = ctrl.step(st, ctrl_plan)
        if status.qp_status != QP_OK:
            res.qp_failures += 1
        # the walk's start tick is answered standing, and its plan (from this tick's state) is walked
        # from the next tick on, as the lockstep stack does (docs/CONTRACTS.md)
        if session.start_due(gt.utime):
            plan = session.solve(session.start(session.pending, cfs))
            if not session.accept(plan):
                raise RuntimeError(f"planner refused the footsteps: {plan.status_reason}")
            res.plans += 1
        if status.touchdown_foot >= 0 and session.last_good is not None:
            res.touchdowns.append((gt.t if hasattr(gt, "t") else gt.utime * 1e-6, status.touchdown_foot,
                                   gt.p_world_foot[status.touchdown_foot].copy()))  # fmt: skip
            _, req = session.touchdown(status.touchdown_foot, cfs)
            if req is not None and session.accept(session.solve(req)):
                res.plans += 1
        elif status.replan_request:  # the COM left its plan's tube (ControllerConfig.tube_replan)
            req = session.swing_request(cfs)
            if not isinstance(req, str) and session.accept(session.solve(req)):
                res.plans += 1
                res.tube_replans += 1
        if plan_lag:  # a plan accepted in this tick reaches the controller plan_lag ticks later
            newest = session.last_good
            sent = plans_in_flight[-1][1] if plans_in_flight else ctrl_plan
            if newest is not None and newest is not sent:
                plans_in_flight.append((k + plan_lag, newest))
        jc = JointCommand(cmd.tau, cmd.kp, cmd.kd, cmd.q_d, cmd.v_d, sensor_tick=gt.tick)
        if lat_ticks is None:
            delayed.append(jc)
            sim.set_command(delayed.pop(0) if len(delayed) > walk.command_delay_ticks else delayed[0])
        else:
            in_flight.append((k + max(walk.command_delay_ticks, int(lat_ticks[k])), jc))
            n = 0  # the newest arrived command; the older ones are dropped, a step without one holds
            for i, (arrival, _) in enumerate(in_flight):
                if arrival <= k:
                    n = i + 1
            sim.set_command(in_flight[n - 1][1] if n else None)
            del in_flight[:n]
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
            if walk.stop_on_fall:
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
    ap.add_argument("--double-support", type=float, default=0.0,
                    help="[s] (default 0: the planner's gait rules choose it)")
    ap.add_argument("--first-step", type=float, default=None,
                    help="flat walks: first footstep this far ahead of the other [m] (default: half a step)")
    ap.add_argument("--final-advance", type=float, default=0.0,
                    help="flat walks: the last footstep this far ahead of the leading foot [m]")
    ap.add_argument("--heel-toe", action="store_true", help="heel strike and toe-off on any footstep"
                    " (without it the planner's gait rules decide)")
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
    ap.add_argument("--latency", default=None, metavar="MEDIAN_MS[,SIGMA[,RHO[,SEED]]]|rt",
                    help="the real-time chain's latency as a random process (LatencyModel; rt: as measured)")
    ap.add_argument("--plan-latency", type=float, default=0.0, metavar="S",
                    help="plans reach the controller this long after the tick they answer [s] (real time)")
    ap.add_argument("--model-error", type=int, default=None, metavar="SEED",
                    help="the simulated robot's masses, COMs and a torso payload off by this seed's draw")
    add_service_set_arguments(ap)
    args = ap.parse_args(argv)
    from services.common.pin_model import nominal_sole_xy

    left, right = nominal_sole_xy()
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
    # configs: the planner options above, then --*-set
    configs = {"planner": {}, "controller": {}, "estimator": {}}
    aliases = {"com_height_m": args.com_height, "cop_offset_x_m": args.cop_offset,
               "swing_height_profile": args.swing_height_profile}
    configs["planner"] = deep_update(configs["planner"], {k: v for k, v in aliases.items() if v is not None})
    try:
        for name in configs:
            option = f"--{name}-set"
            configs[name] = deep_update(configs[name], parse_sets(getattr(args, f"{name}_set"), option))
    except ConfigError as e:
        ap.error(str(e))
    walk = InprocWalk(steps, args.period, args.double_support,
                      args.heel_toe, args.torso_pitch, args.terrain, opts, args.duration, seed=args.seed,
                      noise=args.noise, pushes=tuple(args.push), state_source=args.state,
                      command_delay_ticks=args.command_delay_ticks,
                      command_latency=None if args.latency is None else LatencyModel.parse(args.latency),
                      plan_latency_s=args.plan_latency, model_error=args.model_error,
                      **configs)
    try:
        res = run_walk(walk, progress=True)
    except ConfigError as e:  # a field name or value the configs do not have
        ap.error(str(e))
    print(
        f"fell={res.fell} at {res.fell_t}  touchdowns={len(res.touchdowns)}/{len(steps)}  plans={res.plans}"
        f" (tube replans {res.tube_replans})  "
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
