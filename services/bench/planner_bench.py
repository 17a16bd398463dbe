"""DDP planner timing (paper IV-A: one 3-step replan within 50 ms).

Walks flat, stair and rough footstep sets: a first plan from standing, then a warm-started 3-step
replan at every touchdown from the previous plan's state there, perturbed by a seeded tracking
error (1 cm, 5 cm/s), as the node does. Reports solve time p50/p99/max [ms] against the budget,
iterations and cost per knot, and the cold (LQR-initialised) replans for comparison.
"""

from __future__ import annotations

import numpy as np

from services.planner.config import PlannerConfig
from services.planner.core import ComFeetState, Footstep, FootstepPlan, Planner

BUDGET_MS = 50.0
WALKS = 3  # repetitions of each footstep set
STEP_WIDTH_M = 0.25


def _stats(a) -> dict:
    a = np.asarray(a, dtype=float)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def footstep_set(name: str, seed: int = 0):
    """(FootstepPlan, height function or None) of a named set."""
    y = [0.5 * STEP_WIDTH_M, -0.5 * STEP_WIDTH_M]
    rng = np.random.default_rng(seed)
    height_fn = None
    steps = []
    if name == "flat":
        for i in range(10):
            f = i % 2
            steps.append(Footstep(f, ((i + 1) * 0.4 if i < 9 else 3.6, y[f], 0.0), 0.0))
    elif name == "stairs":  # the paper's 0.2 m rise, 0.4 m run, one footstep per stair
        rise, run = 0.2, 0.4
        for i in range(8):
            f = i % 2
            x = (i + 1) * run if i < 7 else 7 * run
            steps.append(Footstep(f, (x, y[f], rise * (min(i, 6) + 1)), 0.0))

        def height_fn(x, _y):
            return rise * min(7, max(0, int(np.floor((x - 0.5 * run) / run)) + 1))
    elif name == "rough":
        from services.common.terrain import make_terrain

        terrain = make_terrain("rough", seed=seed, start_x=0.3)
        height_fn = terrain.height_at
        x = 0.0
        for i in range(10):
            f = i % 2
            x += 0.3 + rng.uniform(-0.05, 0.05)
            px, py = x, y[f] + rng.uniform(-0.03, 0.03)
            steps.append(Footstep(f, (px, py, float(height_fn(px, py))), float(rng.uniform(-0.1, 0.1))))
    else:
        raise ValueError(name)
    return FootstepPlan(tuple(steps), 0.8, 0.15, plan_id=1), height_fn


def walk(name: str, planner: Planner, rng, cold_too: bool = True) -> dict:
    fplan, _ = footstep_set(name)
    cfg = planner.config
    w = STEP_WIDTH_M / 2
    state = ComFeetState(0, np.array([0, 0, cfg.com_height_m, 0, 0, 0]), np.array([[0, w, 0], [0, -w, 0.0]]),
                         np.array([[0, 0, 0, 1.0]] * 2))
    res = planner.plan(fplan, 0, state, from_standing=True)
    assert res.plan.status == 0, res.plan.status_reason
    out = {"first_ms": [res.plan.solve_ms], "replan_ms": [], "iterations": [], "cost_per_knot": [],
           "cold_ms": [], "cold_iterations": [], "knots": []}
    prev = res.plan
    for k in range(1, len(fplan.steps) + 1):
        t_td = max(p.t_end_s for p in prev.phases if p.swing_foot >= 0 and p.step_index == k - 1)
        i_ds = next(i for i, p in enumerate(prev.phases) if p.t_start_s >= t_td - 1e-9)
        X = prev.com_reference(t_td) + np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3)])
        st = ComFeetState(prev.t0_utime + int(round(t_td * 1e6)), X, prev.phases[i_ds].p_world_foot_end,
                          prev.phases[i_ds].quat_world_foot_end)
        r = planner.plan(fplan, k, st, from_standing=False, previous=prev)
        assert r.plan.status == 0, r.plan.status_reason
        out["replan_ms"].append(r.plan.solve_ms)
        out["iterations"].append(r.plan.iterations)
        out["cost_per_knot"].append(r.plan.cost / r.plan.num_knots)
        out["knots"].append(r.plan.num_knots)
        if cold_too:
            c = planner.plan(fplan, k, st, from_standing=False)
            out["cold_ms"].append(c.plan.solve_ms)
            out["cold_iterations"].append(c.plan.iterations)
        prev = r.plan
    return out


def run() -> dict:
    results = {}
    rng = np.random.default_rng(0)
    for name in ("flat", "stairs", "rough"):
        _, height_fn = footstep_set(name)
        planner = Planner(PlannerConfig(), height_fn=height_fn)
        acc: dict[str, list] = {}
        for _ in range(WALKS):
            for key, vals in walk(name, planner, rng).items():
                acc.setdefault(key, []).extend(vals)
        replan = np.asarray(acc["replan_ms"])
        results[name] = {
            "replan_ms": _stats(replan),
            "budget_ms": BUDGET_MS,
            "deadline_misses": int(np.sum(replan > BUDGET_MS)),
            "replans": int(len(replan)),
            "first_plan_ms": _stats(acc["first_ms"]),
            "cold_replan_ms": _stats(acc["cold_ms"]),
            "iterations_mean": float(np.mean(acc["iterations"])),
            "iterations_max": int(np.max(acc["iterations"])),
            "cold_iterations_mean": float(np.mean(acc["cold_iterations"])),
            "cost_per_knot_mean": float(np.mean(acc["cost_per_knot"])),
            "knots_max": int(np.max(acc["knots"])),
        }
    return results


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
