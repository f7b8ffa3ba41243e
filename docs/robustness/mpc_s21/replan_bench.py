"""CPU time of the hopping study's re-plan (two cycles ahead, 5 iterations, 1 timing step)
from the plan's own states at the start of the flight and of the stance, 40 times each
(session 21). Run it with two checkouts alternately, on an idle machine, and compare the
two side by side (the same machine varied by 20 % between runs of one checkout):

    PYTHONPATH=OLD python docs/robustness/mpc_s21/replan_bench.py OUT_OLD.json
    PYTHONPATH=NEW python docs/robustness/mpc_s21/replan_bench.py OUT_NEW.json

Session 22: an optional second argument ``K`` sets ``MPCOptions(hessian_reuse=K)``; every
re-plan after the first of each phase then starts from the kept matrix (``reset()``
forgets it, so the script keeps it across its resets); a third, 0 or 1, sets
``MPCOptions(final_resolve=...)`` (default 1). Prints a table (median / min / p90 [ms], and the plan's cost, which both must share) and
writes it as JSON."""
import json
import sys

import numpy as np

from stiffopt.experiments import robustness_hopping as RH
from stiffopt.io import atomic_write
from stiffopt.mpc import MPCOptions

prob, sol, gait = RH.hopping_plan()
reuse = int(sys.argv[2]) if len(sys.argv) > 2 else 0
resolve = bool(int(sys.argv[3])) if len(sys.argv) > 3 else True
c = RH._controller(prob, sol, MPCOptions(max_iter=5, max_outer=1,
                                         temporal_method="quasi-newton", hessian_reuse=reuse,
                                         final_resolve=resolve),
                   delay=False, cyclic=True, cycles=2)
c.reset()
RH.hop_run(c.policy, gait["x0"], 1.5)           # a few hops first (the study's path)
rows = {}
for j in (0, 1):
    x = np.asarray(sol.x[j][0])
    cpu, cost = [], None
    for _ in range(40):
        kept = c._hessians
        c.reset()
        c._hessians = kept          # (reset() forgets the matrix of hessian_reuse)
        r = c.replan(j, 0.0, x)
        cpu.append(1e3 * r.cpu_s)
        cost = r.cost
    a = np.array(cpu)
    rows[["flight", "stance"][j]] = {"median_ms": float(np.median(a)), "min_ms": float(a.min()),
                                     "p90_ms": float(np.percentile(a, 90)), "cost": cost,
                                     "hessian_reuse": reuse, "final_resolve": resolve}
print(f"{'re-plan at':12s} {'median':>8s} {'min':>8s} {'p90':>8s}  cost")
for k, v in rows.items():
    print(f"{k:12s} {v['median_ms']:8.1f} {v['min_ms']:8.1f} {v['p90_ms']:8.1f}  {v['cost']:.6f}")
if len(sys.argv) > 1:
    atomic_write(sys.argv[1], json.dumps(rows, indent=1))
