"""Boxed double pendulum (crocoddyl_peer) under ILQROptions candidates: iterations, J."""
import sys, json
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import numpy as np
import stiffopt as so
import crocoddyl_peer as cp
CANDS = {"default": {}, "croc": dict(reg_alpha=0.75, reg_hold=0.015),
         "h03_003": dict(reg_alpha=0.3, reg_hold=0.03), "h03_01": dict(reg_alpha=0.3, reg_hold=0.1),
         "h075_01": dict(reg_alpha=0.75, reg_hold=0.1)}
if len(sys.argv) > 1:
    CANDS = {k: v for k, v in CANDS.items() if k in sys.argv[1:]}
_, P = cp.pendulum_numbers()
for N in (100, 400):
    prob = cp.pendulum_stiffopt(N, P, True)
    u0 = np.zeros((N, 2))
    for name, kw in CANDS.items():
        sol = so.solve(prob, u0, options=so.ILQROptions(max_iter=500, tol=1e-10, **kw))
        print(f"N{N} {name:10s} {sol.status.name:16s} {sol.iterations:4d} {sol.cost:.7g}", flush=True)
