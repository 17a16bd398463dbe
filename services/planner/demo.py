"""A picture like the paper's Fig. 3: COM x, y, z and the controls px, py, Fz/mg over time, the
initial (LQR, II-B) trajectory dashed, the DDP-optimised one solid, the references X*, u* in red.

    python -m services.planner.demo --out PATH [--steps N --step-length M --terrain flat|stairs]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from services.common.constants import GRAVITY_MPS2
from services.common.status import PLAN_OK
from services.planner.config import PlannerConfig
from services.planner.core import ComFeetState, Footstep, FootstepPlan, Planner

STEP_WIDTH_M = 0.25  # lateral distance between the feet [m]


def straight_walk(steps: int, step_length: float, step_width: float = STEP_WIDTH_M, stair_height: float = 0.0,
                  stair_run: float = 0.0, period: float = 0.8, double_support: float = 0.15,
                  first_foot: int = 0, heel_toe: bool = False) -> tuple[FootstepPlan, ComFeetState]:
    """A straight walk from standing with the feet side by side at x = 0: `steps` footsteps of
    `step_length` [m] (the last one brings the feet together). With stair_run > 0 the sole heights
    follow stairs of `stair_height` [m] rise and `stair_run` [m] run starting at x = stair_run / 2."""
    y = [0.5 * step_width, -0.5 * step_width]

    def height(x: float) -> float:
        if stair_run <= 0:
            return 0.0
        return stair_height * max(0, math.floor((x - 0.5 * stair_run) / stair_run) + 1)

    out = []
    x = 0.0
    for i in range(steps):
        f = (first_foot + i) % 2
        x = x + step_length if i < steps - 1 else x
        out.append(Footstep(f, (x, y[f], height(x)), 0.0))
    fplan = FootstepPlan(tuple(out), period, double_support, 0.0, heel_toe, plan_id=1)
    cfg = PlannerConfig()
    state = ComFeetState(0, np.array([0.0, 0.0, cfg.com_height_m, 0, 0, 0]),
                         np.array([[0.0, y[0], 0.0], [0.0, y[1], 0.0]]), np.array([[0.0, 0, 0, 1]] * 2))
    return fplan, state


def stairs_height_fn(stair_height: float, stair_run: float):
    def h(x: float, y: float) -> float:
        return stair_height * max(0, math.floor((x - 0.5 * stair_run) / stair_run) + 1)

    return h


def figure(result, path: str, title: str = "") -> None:
    """Write the Fig. 3-like PNG of a PlanResult."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sol, prob = result.solution, result.problem
    t = np.arange(prob.N + 1) * prob.dt
    tu = t[:-1]
    mg = prob.m * GRAVITY_MPS2
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, ("x", "y", "z"), strict=True)):
        ax.plot(t, prob.Xref[:, i], "r-", lw=1.0, label=f"{name}* (X*)")
        ax.plot(t, sol.X_init[:, i], "b--", lw=1.0, label=f"{name}0 (initial)")
        ax.plot(t, sol.X[:, i], "b-", lw=1.6, label=f"{name}1 (DDP)")
        if i < 2:
            ax.plot(tu, prob.uref[:, i], "r:", lw=1.0, label=f"p{name}d (u*)")
            ax.plot(tu, sol.u_init[:, i], "g--", lw=1.0, label=f"p{name}0 (initial)")
            ax.plot(tu, sol.u[:, i], "g-", lw=1.6, label=f"p{name}1 (DDP)")
            ax.set_ylabel(f"{name} [m]")
        else:
            ax2 = ax.twinx()
            ax2.plot(tu, sol.u_init[:, 2] / mg, "g--", lw=1.0, label="Fz0/mg (initial)")
            ax2.plot(tu, sol.u[:, 2] / mg, "g-", lw=1.6, label="Fz1/mg (DDP)")
            ax2.set_ylabel("Fz / mg")
            ax2.legend(loc="lower right", fontsize=7)
            ax.plot(t, prob.pz, "k:", lw=1.0, label="pz (support height)")
            ax.set_ylabel("z [m]")
        ax.legend(loc="upper left", fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    plan = result.plan
    fig.suptitle(title or f"DDP COM plan: {sol.iterations} iterations, cost {sol.cost:.1f},"
                          f" {plan.solve_ms:.1f} ms")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="PNG path")
    ap.add_argument("--steps", type=int, default=3, help="number of footsteps")
    ap.add_argument("--step-length", type=float, default=0.3, help="step length [m]")
    ap.add_argument("--terrain", choices=("flat", "stairs"), default="flat")
    ap.add_argument("--stair-height", type=float, default=0.2, help="stair rise [m]")
    ap.add_argument("--period", type=float, default=0.8, help="step period [s]")
    ap.add_argument("--double-support", type=float, default=0.15, help="double support [s]")
    args = ap.parse_args(argv)
    stairs = args.terrain == "stairs"
    fplan, state = straight_walk(args.steps, args.step_length,
                                 stair_height=args.stair_height if stairs else 0.0,
                                 stair_run=args.step_length if stairs else 0.0, period=args.period,
                                 double_support=args.double_support)
    hf = stairs_height_fn(args.stair_height, args.step_length) if stairs else None
    planner = Planner(PlannerConfig(horizon_steps=max(3, args.steps)), height_fn=hf)
    res = planner.plan(fplan, 0, state, from_standing=True)
    if res.plan.status != PLAN_OK:
        print(f"plan refused: {res.plan.status_reason}")
        return 1
    figure(res, args.out)
    print(f"wrote {args.out}: {res.solution.iterations} iterations, cost {res.solution.cost:.2f},"
          f" {res.plan.solve_ms:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
