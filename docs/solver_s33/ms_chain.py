"""The multi-swing chain (dt 10 ms) and the fixed-time solves at w_q 100 / 1000 from it
(tests/test_multiswing.py::test_fixed_time_solves_end_converged); which code: PYTHONPATH."""
import sys, numpy as np
import stiffopt as so
from stiffopt.experiments import multiswing as ms
print(so.__file__)
mp, u_init, multi = ms.solve_chain(dt=0.01)
print("chain", multi.status.name, multi.iterations, multi.cost)
for w in (100.0, 1000.0):
    p2 = ms.multiswing_problem(dt=0.01, w_q=w)
    sol = so.solve(p2, [np.asarray(u) for u in multi.u], options=ms.SOLVER_OPTIONS)
    print("w_q", w, sol.status.name, sol.iterations, sol.cost, flush=True)
