import numpy as np
from stiffopt.experiments import robustness as R, multiswing as ms
from stiffopt.io import load
from stiffopt.mpc import MPCOptions
cfg = R.FULL
sol = load("/tmp/s10/plan"); mp = ms.multiswing_problem(0.01, ms.W_Q)
base = MPCOptions(max_iter=20, max_outer=1, solver=ms.SOLVER_OPTIONS, reference="interpolate",
                  min_remaining=cfg["ms_min_remaining"], replan_period=0.1, period_budget=(5, 0))
c = R._controller(mp, sol, base, False, params=R.planning_params(mp.params, 100.0))
for j, k in ((1, 20), (1, 30), (1,40)):
    N = len(sol.u[j]); t = float(sol.t[j][k] - sol.t[j][0]); x = np.asarray(sol.x[j][k])
    for steps in (None, N - k, N-k):
        c.reset(); r = c.replan(j, t, x, steps=steps, periodic=True)
        print(j, k, steps, r.status.name, f"J {r.cost:.4f} warm {r.warm_cost:.4f} cpu {1e3*r.cpu_s:.0f} ms", flush=True)
