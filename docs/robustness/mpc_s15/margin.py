"""Session 15: the multi-swing plan with an actuator reserve.

    python margin.py PLAN MARGIN OUT

The study's plan (plan.py of mpc_s14, saved in PLAN) commands its servos at a bound on
82-99 % of its steps, and the box QP gives clamped controls no feedback, so neither the
time-indexed law nor a re-plan has authority left where a robot needs more effort than its
model (a weaker spring, a heavier arm). Here the plan is re-optimized (Algorithm 1, from
PLAN's controls clipped and its durations) inside the box shrunk by MARGIN (a fraction of
each servo's range at each end), and its feedback gains are then evaluated on the real box
(a gains-only pass at the margin plan's trajectory, where no control is clamped). The
result, saved in OUT, runs through explore.py like any plan.
"""
import sys
import time

import numpy as np

import jax.numpy as jnp

from stiffopt import Status, ilqr
from stiffopt import solver as S
from stiffopt.experiments import multiswing as ms
from stiffopt.experiments import robustness as R
from stiffopt.io import load, save_solution
from stiffopt.temporal import solve_spatiotemporal

plan, margin, out = sys.argv[1], float(sys.argv[2]), sys.argv[3]
mp = ms.multiswing_problem(R.FULL["ms_dt"], ms.W_Q)
sol = load(plan)
lo, hi = mp.bounds()
span = hi - lo
lo_m, hi_m = lo + margin * span, hi - margin * span
inner = mp.replace(u_min=lo_m, u_max=hi_m)
t = time.time()
m = solve_spatiotemporal(inner, [np.clip(np.asarray(u), lo_m, hi_m) for u in sol.u],
                         durations=sol.durations, options=ms.SOLVER_OPTIONS,
                         temporal=ms.temporal_options(R.FULL["ms_outer"]), progress=False)
print(f"margin {margin}: J {m.cost:.4f} ({m.status.name}, {time.time() - t:.0f} s) against "
      f"{sol.cost:.4f}; durations {np.round(m.durations, 4).tolist()} against "
      f"{np.round(sol.durations, 4).tolist()}", flush=True)
for j, u in enumerate(m.u):
    u = np.asarray(u)
    at = np.mean(np.isclose(u, lo_m, atol=1e-4) | np.isclose(u, hi_m, atol=1e-4), axis=0)
    print(f"  phase {j}: at the shrunk bounds on {np.round(100 * at, 1).tolist()} % of steps")
# the gains on the real box: the gains-only step of a finished state at the margin
# plan's trajectory (what every solve's final gains are), on the real problem
data = mp.data(durations=m.durations)
opts = S.traced_options(ms.SOLVER_OPTIONS)
st = ilqr.jit_init(mp, data, tuple(jnp.asarray(u) for u in m.u), opts)
st = S.finish(mp, data, st, opts, m.status)
full = S.make_solution(mp, data, st, ms.SOLVER_OPTIONS, Status(int(st.status)), [],
                       info=dict(m.info))
gap = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(full.u, m.u))
print(f"gains on the real box: J {full.cost:.4f}, controls moved by {gap:.2e}, "
      f"mean |L| {np.mean([np.abs(np.asarray(L)).mean() for L in full.gains]):.3g} against "
      f"{np.mean([np.abs(np.asarray(L)).mean() for L in m.gains]):.3g} on the shrunk box",
      flush=True)
full.info.update(margin=margin, margin_solve=m.status.name, margin_cost=m.cost)
save_solution(out, full)
