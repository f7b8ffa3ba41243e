"""Prototype: the swing's control box as a quadratic penalty on unclipped controls (no clip
in the forward pass), the penalty weight raised in stages (warm-started): full steps?"""
import sys, time, dataclasses
import numpy as np, jax, jax.numpy as jnp, stiffopt as so
from stiffopt.experiments import brachiation as bx
ds, dt, T = float(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
prob = bx.swing_problem(d_start=ds, d_target=dt, N=400)
lo, hi = np.asarray(prob.data().u_min), np.asarray(prob.data().u_max)
ph = prob.phases[0]
def pen_cost(x, u, p, h=ph.running_cost):
    v = jnp.maximum(u - p["hi"], 0.0) + jnp.maximum(p["lo"] - u, 0.0)
    return h(x, u, p) + p["w_box"] * (v @ v)
params = dict(prob.params); params.update(hi=jnp.asarray(hi), lo=jnp.asarray(lo), w_box=0.0)
pp = prob.replace(phases=[dataclasses.replace(ph, running_cost=pen_cost)], u_min=None, u_max=None, params=params)
dur = np.array([T])
ref = so.solve(prob, np.zeros((400, 2)), durations=dur)
print("box (clip):", ref.status.name, ref.iterations, ref.cost)
u = np.zeros((400, 2)); tot = 0; t0 = time.time()
for w in (1e1, 1e2, 1e3, 1e4, 1e5, 1e6):
    params["w_box"] = w
    s = so.solve(pp.replace(params=dict(params)), u, durations=dur)
    u = np.asarray(s.u[0]); tot += s.iterations
    viol = float(np.max(np.maximum(u - hi, 0) + np.maximum(lo - u, 0)))
    print(f"w={w:.0e} {s.status.name} it={s.iterations} J_pen={s.cost:.6f} max_viol={viol:.2e}")
print("total", tot, f"{time.time()-t0:.1f}s")
fin = so.solve(prob, np.clip(u, lo, hi), durations=dur)
print("then box from the clipped penalty solution:", fin.status.name, fin.iterations, fin.cost)
