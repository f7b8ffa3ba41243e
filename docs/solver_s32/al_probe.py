"""Probe (session 32): the swing's control box as an augmented Lagrangian on unclipped
controls (no clip in the forward pass), against the clipped box-limited iLQR.

The node's multipliers are looked up through an added time state (dt/dt = 1, exact at the
nodes, where the running cost is evaluated). Inequalities ``g = (u - hi, lo - u) <= 0``;
the term ``(max(0, lam + rho g)^2 - lam^2) / (2 rho)`` per node; after each inner solve
(warm-started) ``lam <- max(0, lam + rho g)``, rho x10 where the violation fell by less
than 4x. Stops when the largest violation is below 1e-6.

    python docs/solver_s32/al_probe.py [D_START D_TARGET T [RHO]]
"""
import dataclasses
import sys
import time

import jax.numpy as jnp
import numpy as np

import stiffopt as so
from stiffopt.experiments import brachiation as bx

ds, dt_, T = (float(a) for a in sys.argv[1:4]) if len(sys.argv) > 3 else (0.42, 0.46, 0.8065)
rho0 = float(sys.argv[4]) if len(sys.argv) > 4 else 1e2
N = 400
prob = bx.swing_problem(d_start=ds, d_target=dt_, N=N)
lo, hi = np.asarray(prob.data().u_min), np.asarray(prob.data().u_max)
ph = prob.phases[0]
dt = T / N


def dyn(x, u, p, f=ph.dynamics):
    return jnp.concatenate([f(x[:8], u, p), jnp.ones(1)])


def run(x, u, p, h=ph.running_cost):
    k = jnp.clip(jnp.floor(x[8] / p["dt"] + 1e-6).astype(int), 0, N - 1)
    lam = p["lam"][k]
    g = jnp.concatenate([u - p["hi"], p["lo"] - u])
    al = (jnp.sum(jnp.maximum(0.0, lam + p["rho"] * g) ** 2) - jnp.sum(lam ** 2)) / (2 * p["rho"])
    return h(x[:8], u, p) + al / p["dt"]          # the running cost is summed times dt


def term(x, p, phi=prob.terminal_cost):
    return phi(x[:8], p)


params = dict(prob.params)
params.update(hi=jnp.asarray(hi), lo=jnp.asarray(lo), dt=dt, rho=rho0,
              lam=jnp.zeros((N, 4)))
init = prob.initial_state
aug = so.HybridProblem(
    [dataclasses.replace(ph, dynamics=dyn, running_cost=run)], [], term, 9, 2,
    x0=np.concatenate([np.asarray(prob.x0), [0.0]]), params=params,
    integrator=prob.integrator,
    initial_state=None if init is None else
    (lambda x0, p: jnp.concatenate([init(x0[:8], p), x0[8:]])))
dur = np.array([T])
t0 = time.perf_counter()
ref = so.solve(prob, np.zeros((N, 2)), durations=dur)
print(f"box (clip): {ref.status.name} {ref.iterations} iterations, J {ref.cost:.7f}, "
      f"{time.perf_counter() - t0:.2f} s with compilation")
u, total, viol_prev = np.zeros((N, 2)), 0, np.inf
for outer in range(20):
    s = so.solve(aug.replace(params=dict(params)), u, durations=dur)
    u = np.asarray(s.u[0])
    total += s.iterations
    g = np.concatenate([u - hi, lo - u], axis=1)
    viol = float(np.max(np.maximum(g, 0.0)))
    J = so.solve(prob, np.clip(u, lo, hi), durations=dur,
                 options=so.ILQROptions(max_iter=1)).history[0]["cost"]
    print(f"outer {outer}: rho {params['rho']:.0e} {s.status.name} {s.iterations} iterations,"
          f" max violation {viol:.2e}, J of the clipped controls {J:.7f}")
    params["lam"] = jnp.maximum(0.0, params["lam"] + params["rho"] * g)
    if viol < 1e-6:
        break
    if viol > 0.25 * viol_prev:
        params["rho"] = params["rho"] * 10
    viol_prev = viol
print(f"total {total} inner iterations")
