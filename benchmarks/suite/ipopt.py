"""CasADi + IPOPT formulation of a :class:`~suite.spec.SuiteProblem`.

Direct multiple shooting on the same discretization as stiffopt: per phase ``N_j`` steps of
the problem's integrator (RK4 or explicit Euler) with zero-order-hold controls and the
left-rectangle running cost, resets and via costs at the switches, and every phase duration
a decision variable in the same box as stiffopt's default (nominal / 4 ... 4 nominal) where
the problem's times are free. Initial guess: the problem's constant control rolled out at
the nominal durations (stiffopt's start). The problem's callables are evaluated on CasADi
symbols (:func:`suite.spec.casadi_ops`), once per phase, as CasADi functions.
"""
from __future__ import annotations

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import stiffopt as so

from .spec import SuiteProblem, casadi_ops

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from casadi_swing import run_ipopt  # noqa: E402


def _step(ca, f, integrator):
    x, u, dt = ca.SX.sym("x", f.size1_in(0)), ca.SX.sym("u", f.size1_in(1)), ca.SX.sym("dt")
    if integrator == "euler":
        xn = x + dt * f(x, u)
    else:
        k1 = f(x, u)
        k2 = f(x + dt / 2 * k1, u)
        k3 = f(x + dt / 2 * k2, u)
        k4 = f(x + dt * k3, u)
        xn = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [x, u, dt], [xn])


def solve(sp: SuiteProblem, verbose=False, max_iter=3000, repeats=0) -> dict:
    """Solve ``sp`` with IPOPT. Returns ``{J, durations, status, iterations, solve_s,
    first_s}``: ``solve_s`` the median of ``repeats`` re-solves of the built problem (after
    CasADi's setup, as stiffopt's times are after compilation), ``first_s`` the first solve
    with the setup (``casadi_swing.run_ipopt``)."""
    import casadi as ca
    M = casadi_ops()
    n, m, p = sp.state_dim, sp.control_dim, sp.params
    xs_sym, us_sym = ca.SX.sym("x", n), ca.SX.sym("u", m)
    opti = ca.Opti()
    lo, hi = sp.duration_bounds
    taus = [opti.variable() if sp.free_time else float(d) for d in sp.durations]
    # initial guess: stiffopt's rollout of the constant guess at the nominal durations
    prob = sp.stiffopt_problem()
    guess = so.rollout(prob, prob.data(), tuple(jnp.tile(sp.guess, (ph.num_steps, 1))
                                                 for ph in sp.phases))
    J = 0
    x_prev = None
    for j, ph in enumerate(sp.phases):
        f = ca.Function("f", [xs_sym, us_sym], [ph.dynamics(xs_sym, us_sym, p, M)])
        h = ca.Function("h", [xs_sym, us_sym], [ph.running(xs_sym, us_sym, p, M)])
        F = _step(ca, f, sp.integrator)
        N = ph.num_steps
        X, U = opti.variable(n, N + 1), opti.variable(m, N)
        dt = taus[j] / N
        if j == 0:
            opti.subject_to(X[:, 0] == np.asarray(sp.x0, dtype=float))
        else:
            reset, via = sp.transitions[j - 1]
            if via is not None:
                J += via(x_prev, p, M)
            opti.subject_to(X[:, 0] == (x_prev if reset is None else reset(x_prev, p, M)))
        for k in range(N):
            opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], dt))
            J += dt * h(X[:, k], U[:, k])
        if sp.u_min is not None:
            opti.subject_to(opti.bounded(np.asarray(sp.u_min)[:, None] @ np.ones((1, N)), U,
                                         np.asarray(sp.u_max)[:, None] @ np.ones((1, N))))
        if sp.free_time:
            opti.subject_to(opti.bounded(lo[j], taus[j], hi[j]))
            opti.set_initial(taus[j], float(sp.durations[j]))
        opti.set_initial(X, np.asarray(guess[j]).T)
        opti.set_initial(U, np.tile(sp.guess[:, None], (1, N)))
        x_prev = X[:, N]
    J += sp.terminal(x_prev, p, M)
    if sp.duration_cost is not None:
        J += sp.duration_cost(ca.vertcat(*taus), p, M)
    opti.minimize(J)
    sol, status, elapsed, first_s = run_ipopt(opti, verbose, max_iter, repeats)
    durs = np.array([float(sol.value(t)) if not isinstance(t, float) else t for t in taus])
    return {"J": float(sol.value(J)), "durations": durs.tolist(), "status": status,
            "iterations": int(opti.stats()["iter_count"]), "solve_s": elapsed,
            "first_s": first_s}
