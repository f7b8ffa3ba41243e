"""Re-plan compute time of the receding-horizon controller (stiffopt.mpc) on this CPU.

One hopping cycle (flight + stance, N = 100 + 40, RK4), the two-cycle horizon the hopping
study re-plans (``horizon_cycles = 2``: the rest of this cycle and the next; also with the
next cycle on 25 flight / 40 stance steps, ``tail_steps``, as the study plans it), and the
remaining multi-swing
(dt = 10 ms, N = 520 + 70 + 80; also with the swings after the current one on half their
steps, ``lookahead_steps``), re-planned from perturbed states at several points of the
movement with the studies' budget (5 iLQR iterations, 1 timing iteration) and a larger
one; and swings 2-3 re-planned at the plan's nodes on the steps left
(``MPCOptions.period_steps``), with a timing step or at fixed durations; the ``joint`` rows
re-plan by the joint iLQR over controls and durations (``temporal_method="joint"``). Prints a table (median / p95 / max [ms]) and writes ``OUT/mpc_replan.json``. Timings
exclude the first compilation (``MPCController.warmup``). Never used in tests.

    python benchmarks/mpc_replan.py [--quick] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from stiffopt.problems import hopping as H
from stiffopt.experiments import multiswing as ms
from stiffopt.experiments import robustness as R
from stiffopt.experiments import robustness_brachiation as B
from stiffopt.experiments import robustness_hopping as RH
from stiffopt.io import atomic_write, load
from stiffopt.mpc import MPCController, MPCOptions, replan_summary


def replans(prob, sol, opts, points, rng, scale, cycles=1, aligned=False, tail_steps=None,
            lookahead_steps=None):
    """Re-plans from perturbed states at the fractions ``points`` of each phase; with
    ``aligned`` the re-plans of ``opts.period_steps`` (at a node, the steps left kept)."""
    c = MPCController(prob, sol, opts, cyclic=cycles > 1, horizon_cycles=cycles,
                      wrap=RH.HOP_WRAP if cycles > 1 else None, tail_steps=tail_steps,
                      lookahead_steps=lookahead_steps)
    c.warmup()
    for j, frac in points:
        k = int(frac * (len(sol.t[j]) - 1))
        steps = None
        if aligned:
            P = int(opts.period_steps[j])
            k = max(P * int(round(k / P)), P)
            steps = len(sol.u[j]) - k
        x = sol.x[j][k] * (1 + scale * rng.standard_normal(sol.x[j][k].shape))
        c.reset()
        c.replan(j, float(sol.t[j][k] - sol.t[j][0]), x, steps, periodic=aligned)
    jax.clear_caches()   # each step count is a program: free them (LLVM ran out of memory)
    return replan_summary(c.replans)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="bench")
    ap.add_argument("--only", choices=("hopping", "multiswing"), default=None,
                    help="one movement's rows only (the multi-swing's not with --quick)")
    ap.add_argument("--multiswing-plan", default=None, metavar="DIR",
                    help="the multi-swing plan saved by stiffopt.io.save_solution "
                         "(docs/robustness/mpc_s14/plan.py) instead of solving it (minutes)")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    reps = 3 if a.quick else 10
    rows = {}
    if a.only != "multiswing":
        hopping_rows(rows, rng, reps)
    if not a.quick and a.only != "hopping":
        multiswing_rows(rows, rng, reps, a.multiswing_plan)
    print(f"{'case':70s} {'count':>5} {'median':>8} {'p95':>8} {'max':>8}  [ms]")
    for k, r in rows.items():
        print(f"{k:70s} {r['count']:5d} {r['median']:8.1f} {r['p95']:8.1f} {r['max']:8.1f}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "mpc_replan.json", json.dumps(rows, indent=1))


def hopping_rows(rows, rng, reps):
    """One hopping cycle and the two-cycle horizon, with and without the coarse tail."""
    prob, sol, _ = RH.hopping_plan()
    pts = [(j, f) for j in (0, 1) for f in np.linspace(0.0, 0.8, reps)]
    for it, outer in ((5, 1), (10, 2)):
        rows[f"hopping cycle, {it} iter / {outer} outer"] = replans(
            prob, sol, MPCOptions(max_iter=it, max_outer=outer, solver=H.SOLVER_OPTIONS), pts,
            rng, 1e-3)
    # the full grid and the study's coarser next cycle, from the same perturbed states
    tail = R.FULL["hop_tail_steps"]
    for label, t in (("", None), (f", next on {tail} steps", tail)):
        rows[f"hopping, two cycles ahead{label}, 5 iter / 1 outer"] = replans(
            prob, sol, MPCOptions(max_iter=5, max_outer=1, solver=H.SOLVER_OPTIONS), pts,
            np.random.default_rng(1), 1e-3, cycles=2, tail_steps=t)
    # the same re-plans by the joint iLQR over controls and remaining durations
    # (MPCOptions.temporal_method = "joint": 5 iterations in all)
    rows["hopping cycle, joint, 5 iter"] = replans(
        prob, sol, MPCOptions(max_iter=5, max_outer=1, solver=H.SOLVER_OPTIONS,
                              temporal_method="joint"), pts, rng, 1e-3)
    rows["hopping, two cycles ahead, joint, 5 iter"] = replans(
        prob, sol, MPCOptions(max_iter=5, max_outer=1, solver=H.SOLVER_OPTIONS,
                              temporal_method="joint"), pts, rng, 1e-3, cycles=2)


def multiswing_rows(rows, rng, reps, plan=None):
    """The remaining multi-swing, with and without the coarse look-ahead; swings 2-3 on
    the plan's grid."""
    if plan is None:
        mp, msol = B.multiswing_plan(0.01, R.FULL["ms_outer"])
    else:
        mp, msol = ms.multiswing_problem(0.01, ms.W_Q), load(plan)
    pts = [(j, f) for j in (0, 1, 2) for f in np.linspace(0.0, 0.8, reps)]
    # the plan's grid and a look-ahead at half its steps, from the same perturbed states
    half = (None,) + tuple(int(u.shape[0]) // 2 for u in msol.u[1:])
    for label, look in (("", None), (f", look-ahead on {half[1:]} steps", half)):
        rows[f"multi-swing remaining{label}, 5 iter / 1 outer"] = replans(
            mp, msol, MPCOptions(max_iter=5, max_outer=1, solver=ms.SOLVER_OPTIONS), pts,
            np.random.default_rng(2), 1e-3, lookahead_steps=look)
    rows["multi-swing remaining, joint, 5 iter"] = replans(
        mp, msol, MPCOptions(max_iter=5, max_outer=1, solver=ms.SOLVER_OPTIONS,
                             temporal_method="joint"), pts, rng, 1e-3)
    # swings 2 and 3 re-planned every 10 steps on the plan's grid (period_steps)
    pts = [(j, f) for j in (1, 2) for f in np.linspace(0.15, 0.75, reps)]
    # (5 / 1 also with swing 3 as the look-ahead of swing 2's re-plans, same states)
    for it, outer, look in ((5, 1, None), (5, 1, half), (5, 0, None), (20, 1, None)):
        label = "" if look is None else f", look-ahead on {half[1:]} steps"
        rows[f"multi-swing, swings 2-3 every 10 steps{label}, {it} iter / {outer} outer"] = \
            replans(mp, msol, MPCOptions(max_iter=20, max_outer=1, solver=ms.SOLVER_OPTIONS,
                                         period_steps=(None, 10, 10), period_budget=(it, outer),
                                         min_remaining=R.FULL["ms_min_remaining"]),
                    pts, np.random.default_rng(3) if (it, outer) == (5, 1) else rng, 1e-3,
                    aligned=True, lookahead_steps=look)


if __name__ == "__main__":
    main()
