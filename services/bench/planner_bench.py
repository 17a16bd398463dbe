"""DDP planner timing (paper IV-A: one replan within 50 ms).

Walks flat, stair, rough and long-step (5-step horizon) footstep sets: a first plan from standing,
then a warm-started replan at every touchdown from the previous plan's state there, perturbed by a
seeded tracking error (1 cm, 5 cm/s), as the node does, and a cold (LQR-initialised) replan from the
same state. Reports the replan time p50/p99/max [ms] (WalkingPlan.solve_ms, as the node publishes
it: schedule + DDP + plan), its thread CPU time (what a loaded machine does not inflate), the DDP
solve alone, and the same DDP solve by the plain numpy reference (`DDP(compiled=False)`) on the
same problems, one after the other, with the speed-up and the largest difference of the plans.
"""

from __future__ import annotations

import time

import numpy as np

from services.common.status import PLAN_OK
from services.planner.config import PlannerConfig
from services.planner.core import ComFeetState, Footstep, FootstepPlan, Planner
from services.planner.ddp import DDP

BUDGET_MS = 50.0
WALKS = 3  # repetitions of each footstep set
STEP_WIDTH_M = 0.25
FOOTSTEP_SETS = ("flat", "stairs", "rough", "long_steps", "fast")


def _stats(a) -> dict:
    a = np.asarray(a, dtype=float)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def config_of(name: str) -> PlannerConfig:
    """The planner configuration a footstep set is walked with: the default one for every set (its
    gait rules give the long steps and the stairs their settings, services/planner/gait.py)."""
    return PlannerConfig()


def footstep_set(name: str, seed: int = 0):
    """(FootstepPlan, height function or None) of a named set."""
    y = [0.5 * STEP_WIDTH_M, -0.5 * STEP_WIDTH_M]
    rng = np.random.default_rng(seed)
    height_fn = None
    steps = []
    period, double_support, heel_toe = 0.8, 0.15, False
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
    elif name in ("long_steps", "fast"):  # 0.8 m steps with heel strike / toe off, then a 0.3 m capture step
        n = 10 if name == "long_steps" else 16
        period, double_support, heel_toe = (0.8 if name == "long_steps" else 0.7), 0.1, True
        for i in range(n):
            f = i % 2
            steps.append(Footstep(f, (0.8 * (i + 1), y[f], 0.0), 0.0))
        steps.append(Footstep(n % 2, (0.8 * n + 0.3, y[n % 2], 0.0), 0.0))
        steps.append(Footstep((n + 1) % 2, (0.8 * n + 0.3, y[(n + 1) % 2], 0.0), 0.0))
    else:
        raise ValueError(name)
    return FootstepPlan(tuple(steps), period, double_support, heel_toe=heel_toe, plan_id=1), height_fn


def walk(name: str, planner: Planner, rng, cold_too: bool = True) -> dict:
    fplan, _ = footstep_set(name)
    cfg = planner.config
    w = STEP_WIDTH_M / 2
    state = ComFeetState(0, np.array([0, 0, cfg.com_height_m, 0, 0, 0]), np.array([[0, w, 0], [0, -w, 0.0]]),
                         np.array([[0, 0, 0, 1.0]] * 2))
    res = planner.plan(fplan, 0, state, from_standing=True)
    assert res.plan.status == PLAN_OK, res.plan.status_reason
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
        assert r.plan.status == PLAN_OK, r.plan.status_reason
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


class _Recorder:
    """Wraps a Planner's DDP: records each (Problem, warm policy) and the wall time of its solve, and
    the thread CPU time of every plan()."""

    def __init__(self, planner: Planner):
        self.planner, self.ddp = planner, planner.ddp
        self.problems, self.plan_cpu_ms, self.ddp_ms = [], [], []
        planner.ddp = self
        self._plan = planner.plan
        planner.plan = self.plan

    def plan(self, *a, **kw):
        c0 = time.thread_time()
        res = self._plan(*a, **kw)
        self.plan_cpu_ms.append((time.thread_time() - c0) * 1e3)
        return res

    def solve(self, prob, warm=None):
        self.problems.append((prob, warm))
        t0 = time.perf_counter()
        sol = self.ddp.solve(prob, warm)
        self.ddp_ms.append((time.perf_counter() - t0) * 1e3)
        return sol


def compare_to_reference(ddp: DDP, problems: list) -> dict:
    """Each problem solved by `ddp` and by the numpy reference, one after the other (so that both see
    the same machine load): their times, the speed-up and the largest difference of the plans."""
    ref = DDP(ddp.settings, compiled=False)
    fast_ms, ref_ms, diff = [], [], []
    for prob, warm in problems:
        t0 = time.perf_counter()
        a = ddp.solve(prob, warm)
        t1 = time.perf_counter()
        b = ref.solve(prob, warm)
        t2 = time.perf_counter()
        fast_ms.append((t1 - t0) * 1e3)
        ref_ms.append((t2 - t1) * 1e3)
        diff.append(_difference(a, b))
    return {"ddp_ms": _stats(fast_ms), "ddp_reference_ms": _stats(ref_ms),
            "speedup_p50": float(np.median(np.asarray(ref_ms) / np.asarray(fast_ms))),
            "max_difference": float(max(diff))}


def _difference(a, b) -> float:
    """Largest difference of two solutions: X [m, m/s], u relative to m g, K relative to its
    largest entry, cost relative; inf if the iterations differ."""
    if a.iterations != b.iterations:
        return float("inf")
    return float(max(np.abs(a.X - b.X).max(), np.abs(a.u - b.u).max() / (b.u[:, 2].mean()),
                     np.abs(a.K - b.K).max() / max(np.abs(b.K).max(), 1e-300),
                     abs(a.cost - b.cost) / max(abs(b.cost), 1e-300)))


def recorded_problems(name: str, seed: int = 0) -> list:
    """The (Problem, warm policy) of every DDP solve of one walk of a footstep set (first plan, warm
    and cold replans), for tests that compare solvers on them."""
    _, height_fn = footstep_set(name)
    rec = _Recorder(Planner(config_of(name), height_fn=height_fn))
    walk(name, rec.planner, np.random.default_rng(seed))
    return rec.problems


def run(reference: bool = True) -> dict:
    results = {}
    rng = np.random.default_rng(0)
    for name in FOOTSTEP_SETS:
        _, height_fn = footstep_set(name)
        t0 = time.perf_counter()
        planner = Planner(config_of(name), height_fn=height_fn)
        construct_ms = (time.perf_counter() - t0) * 1e3
        rec = _Recorder(planner)
        acc: dict[str, list] = {}
        for _ in range(WALKS):
            for key, vals in walk(name, planner, rng).items():
                acc.setdefault(key, []).extend(vals)
        replan = np.asarray(acc["replan_ms"])
        r = {
            "replan_ms": _stats(replan),
            "budget_ms": BUDGET_MS,
            "deadline_misses": int(np.sum(replan > BUDGET_MS)),
            "replans": int(len(replan)),
            "first_plan_ms": _stats(acc["first_ms"]),
            "cold_replan_ms": _stats(acc["cold_ms"]),
            "plan_cpu_ms": _stats(rec.plan_cpu_ms),  # every plan() of the set, warm and cold
            "ddp_ms": _stats(rec.ddp_ms),
            "planner_construct_ms": construct_ms,
            "iterations_mean": float(np.mean(acc["iterations"])),
            "iterations_max": int(np.max(acc["iterations"])),
            "cold_iterations_mean": float(np.mean(acc["cold_iterations"])),
            "cost_per_knot_mean": float(np.mean(acc["cost_per_knot"])),
            "knots_max": int(np.max(acc["knots"])),
        }
        if reference:
            r["versus_reference"] = compare_to_reference(rec.ddp, rec.problems)
        results[name] = r
    return results


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
