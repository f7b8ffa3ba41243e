import sys, time
import jax, jax.numpy as jnp, numpy as np
from stiffopt.experiments import robustness as R
from stiffopt.experiments import multiswing as ms
from stiffopt.problems import brachiation as bx
from stiffopt.montecarlo import sample_parameters
from stiffopt.mpc import MPCOptions, replan_summary
cfg = R.FULL
name = sys.argv[1]; n = int(sys.argv[2]); delayed = "delayed" in sys.argv
prob, sol = R.swing_plan(cfg["swing_N"])
N = prob.num_steps[0]; P = int(round(0.1 / (sol.durations[0] / N)))
conf = {"period": dict(replan_period=0.1), "steps": dict(period_steps=P), "law": None}[name]
p = prob.params
pb, _ = sample_parameters({"robot": p["robot"], "act": p["act"]}, {k: 0.05 for k in ms.ROBUST_SPREAD}, 200, 7)
nominal = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a, float), (200,) + jnp.shape(a)), p)
params_b = {**nominal, "robot": pb["robot"], "act": pb["act"]}
if conf is None:
    c = R._law_only(prob, sol)
else:
    c = R._controller(prob, sol, MPCOptions(max_iter=5, max_outer=1, solver=bx.SOLVER_OPTIONS, **conf), delayed)
t0 = time.time(); ok = []
for b in range(n):
    ok.append(R.swing_run(prob, sol, c, R._pick(params_b, b))["grasped"])
s = replan_summary(c.replans) if c.replans else {}
print(f"RESULT swing {name} delayed={delayed} P={P}: {sum(ok)} of {n} ({''.join('1' if o else '0' for o in ok)}); replans {s.get('count')} cpu median {s.get('cpu_median', float('nan')):.1f}; {time.time()-t0:.0f} s", flush=True)
