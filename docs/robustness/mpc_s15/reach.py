"""Session 15: can a robot that missed bar 1 reach it at all, knowing its parameters?

    python reach.py PLAN SPREAD ROBOT ...

For each of the study's robots named (seed round(1000 SPREAD), as explore.py), Algorithm 1
on the whole multi-swing from the start, with that robot's true parameters and the MPC's
grasp weights (``robustness.planning_params``), warm-started from PLAN (40 timing steps):
its J, durations and grasp errors on its own model, and how much of its swing-up runs at
a servo bound. A robot no plan brings within 1 cm of bar 1 at any swing-up duration the
loop finds is beyond what any controller of this actuator can do.
"""
import sys
import time

import numpy as np

from stiffopt.experiments import multiswing as ms
from stiffopt.experiments import robustness as R
from stiffopt.io import load
from stiffopt.problems.multiswing import grasp_errors
from stiffopt.temporal import solve_spatiotemporal
from stiffopt.temporal.variables import get_param

plan, spread, robots = sys.argv[1], float(sys.argv[2]), [int(b) for b in sys.argv[3:]]
mp = ms.multiswing_problem(R.FULL["ms_dt"], ms.W_Q)
sol = load(plan)
pb = R._mismatched(mp.params, spread, 200, int(round(1000 * spread)))
lo, hi = mp.bounds()
for b in robots:
    true = R._pick(pb, b)
    p = R.planning_params(true, R.FULL["ms_grasp_weight"])
    t = time.time()
    s = solve_spatiotemporal(mp, list(sol.u), durations=sol.durations, params=p,
                             options=ms.SOLVER_OPTIONS, temporal=ms.temporal_options(40),
                             progress=False)
    e = grasp_errors(s, mp.replace(params=p))
    u = np.asarray(s.u[0])
    at = np.mean(np.isclose(u, lo, atol=1e-4) | np.isclose(u, hi, atol=1e-4), axis=0)
    ratios = {k: round(float(get_param(true, k) / get_param(mp.params, k)), 4)
              for k in ("robot.m2", "act.kappa")}
    print(f"robot {b} (+-{100 * spread:g} %, {ratios}): J {s.cost:.3f} {s.status.name}, "
          f"T1 T2 Tf {np.round(np.cumsum(s.durations), 3).tolist()}, grasp errors "
          f"{[round(1e3 * x, 1) for x in e]} mm, swing-up at a bound "
          f"{np.round(100 * at, 1).tolist()} %, {time.time() - t:.0f} s", flush=True)
