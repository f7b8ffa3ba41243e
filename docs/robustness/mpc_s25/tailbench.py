# The hopping re-plan with the next cycle of its two-cycle horizon on fewer steps (tail_steps), session 25;
# output in tailbench.txt. Run from the repository root: python docs/robustness/mpc_s25/tailbench.py [repeats]
import sys, time, numpy as np
from stiffopt.experiments import robustness_hopping as RH
from stiffopt.mpc import MPCOptions, MPCController
prob, sol, gait = RH.hopping_plan()
tails = {"fine": None, "(50,40)": (50, 40), "(25,40)": (25, 40), "(50,20)": (50, 20), "(25,20)": (25, 20)}
opts = MPCOptions(max_iter=3, max_outer=1, temporal_method="quasi-newton", hessian_reuse=1000, final_resolve=False)
ctl = {}
for k, tail in tails.items():
    c = MPCController(prob, sol, opts, cyclic=True, horizon_cycles=2, wrap=RH.HOP_WRAP, tail_steps=tail)
    c.warmup()
    c.reset(); n, fell = RH.hop_run(c.policy, gait["x0"], 1.5); ctl[k] = c
    print(k, "warm run hops", n, fell, flush=True)
res = {k: {0: [], 1: []} for k in tails}; cost = {}
for rep in range(int(sys.argv[1]) if len(sys.argv) > 1 else 20):
    for k, c in ctl.items():
        for j in (0, 1):
            kept = c._hessians; c.reset(); c._hessians = kept
            r = c.replan(j, 0.0, np.asarray(sol.x[j][0]))
            res[k][j].append(1e3 * r.cpu_s); cost[(k, j)] = (r.cost, r.warm_cost, r.status.name)
for k in tails:
    print(f"{k:10s}", " ".join(f"{['flight','stance'][j]} {np.median(res[k][j]):6.1f} ms (min {np.min(res[k][j]):5.1f}) J {cost[(k,j)][0]:.6f} warm {cost[(k,j)][1]:.4f} {cost[(k,j)][2]}" for j in (0, 1)))
