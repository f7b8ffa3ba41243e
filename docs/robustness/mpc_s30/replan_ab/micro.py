"""Session 30: side by side in one process, the pieces of a re-plan that session 30 changed,
old (copied here) against new, alternating; the median CPU of 30 rounds of 20 calls.

    python micro.py PLAN        # PLAN: the plan saved by ../../mpc_s14/plan.py
"""
import sys, time
from pathlib import Path
import numpy as np, jax, jax.numpy as jnp
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "mpc_s14"))
from common import setup
from stiffopt.mpc import MPCController
from stiffopt.shortened import closed_loop_controls, warm_start
from stiffopt.hybrid import normalize_params
from stiffopt.solver import traced_options, ILQROptions
from stiffopt.experiments import robustness as R, robustness_brachiation as B
mp, sol, opts, delayed = setup(sys.argv[1])
o = delayed._replace(period_budget=(5, 0), lead_budget=None, apply_delay=False)
c = MPCController(mp, sol, o, params=B.planning_params(mp.params, R.FULL["ms_grasp_weight"]))
j = 1; n = int(sol.u[j].shape[0]); T = float(sol.durations[j]); keep = n - 10
t = T * (n - keep) / n; x = c._plan_state(j, t) + 1e-3
sp, data, law, d, params = c._warm(j, t, x, keep)

def old_normalize(params):
    leaves, tree = jax.tree_util.tree_flatten(params)
    host, out = {}, list(leaves)
    for i, v in enumerate(leaves):
        a = np.asarray(v) if not isinstance(v, jax.Array) else v
        if jnp.issubdtype(a.dtype, jnp.floating) or isinstance(v, float):
            if isinstance(v, jax.Array):
                out[i] = jnp.asarray(v, dtype=jnp.float64)
            else:
                host[i] = np.asarray(v, dtype=np.float64)
    for i, a in jax.device_put(host).items():
        out[i] = a
    return jax.tree_util.tree_unflatten(tree, out)

def old_traced(options):
    return ILQROptions(*jax.device_put(tuple(np.asarray(v) for v in options)))

def old_warm():
    u_warm, warm_cost = closed_loop_controls(sp, data, *law)
    u_open, open_cost = closed_loop_controls(sp, data, law[0], law[1], tuple(np.zeros_like(L) for L in law[2]))
    return u_warm, warm_cost, open_cost

opt = c.options.solver._replace(max_iter=5)
pairs = {"normalize_params": (lambda: old_normalize(params), lambda: normalize_params(params)), "data": (lambda: sp.data(durations=d, params=params), lambda: sp.data(durations=d, params=(c.params, params[1]))),
         "traced_options": (lambda: old_traced(opt), lambda: traced_options(opt)),
         "warm start": (old_warm, lambda: warm_start(sp, data, *law))}
for f in [g for p in pairs.values() for g in p]:
    f(); f()
res = {k: ([], []) for k in pairs}
for rnd in range(30):                 # alternate old and new, 20 calls each per round
    for k, (a, b) in pairs.items():
        for which, f in ((0, a), (1, b)):
            c0 = time.process_time()
            for _ in range(20): f()
            res[k][which].append((time.process_time() - c0) / 20 * 1e3)
print(f"{'piece':18s} {'old ms':>8s} {'new ms':>8s}  (median CPU over 30 alternating rounds)")
for k, (a, b) in res.items():
    print(f"{k:18s} {np.median(a):8.3f} {np.median(b):8.3f}")
leaves = jax.tree_util.tree_leaves(params)
import collections
print(collections.Counter(type(v).__name__ for v in leaves))
print(collections.Counter(type(v).__name__ for v in jax.tree_util.tree_leaves(c.params)))
