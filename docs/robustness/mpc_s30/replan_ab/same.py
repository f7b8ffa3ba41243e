"""Session 30: benchmarks/mpc_replan.py's 'multi-swing remaining' re-plans (its states, rng 2,
scale 1e-3) one by one, the second of two rounds: phase, node, cost, status, CPU [ms].
Run once with session 29's code and once with session 30's, one after the other:

    PYTHONPATH=OLD python same.py PLAN 5,1 > same_old.txt   # same20_*.txt: 20,1
    python same.py PLAN 5,1 > same_new.txt
"""
import sys, time
import numpy as np
from stiffopt.experiments import multiswing as ms
from stiffopt.experiments import robustness as R
from stiffopt.io import load
from stiffopt.mpc import MPCController, MPCOptions
mp, msol = ms.multiswing_problem(0.01, ms.W_Q), load(sys.argv[1])
it, outer = (int(v) for v in sys.argv[2].split(","))
c = MPCController(mp, msol, MPCOptions(max_iter=it, max_outer=outer, solver=ms.SOLVER_OPTIONS))
rng = np.random.default_rng(2)
pts = [(j, f) for j in (0, 1, 2) for f in np.linspace(0.0, 0.8, 10)]
xs = []
for j, frac in pts:
    k = int(frac * (len(msol.t[j]) - 1))
    xs.append((j, k, msol.x[j][k] * (1 + 1e-3 * rng.standard_normal(msol.x[j][k].shape))))
for rnd in range(2):
    out = []
    for j, k, x in xs:
        c.reset()
        r = c.replan(j, float(msol.t[j][k] - msol.t[j][0]), x)
        out.append((j, k, r.cost, r.status.name, round(1e3 * r.cpu_s, 1)))
    if rnd == 1:
        for o in out: print(*o, flush=True)
        print("median cpu", np.median([o[-1] for o in out]))
