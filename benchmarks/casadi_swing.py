"""CasADi + IPOPT peer for the single-swing brachiation (Sect. 4.3 / 4.4), free final time.

Direct multiple shooting with the same model, cost, discretization (RK4, N steps,
zero-order-hold controls, left-rectangle running cost) and initial guess (u = 0 rolled out
at T = 0.8 s) as stiffopt. The model is re-written with CasADi symbols here and checked
against stiffopt's JAX model at random states before solving.

    python benchmarks/casadi_swing.py [--N 400] [--fixed-stiffness]
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def casadi_dynamics(ca, robot, act):
    x = ca.SX.sym("x", 8)
    u = ca.SX.sym("u", 2)
    p, a = robot, act
    q1, q2, dq1, dq2, qm1, qm2, dqm1, dqm2 = [x[i] for i in range(8)]
    c2, s2 = ca.cos(q2), ca.sin(q2)
    m22 = p.I2 + p.m2 * p.lc2 ** 2
    m12 = m22 + p.m2 * p.l1 * p.lc2 * c2
    m11 = p.I1 + p.m1 * p.lc1 ** 2 + p.I2 + p.m2 * (p.l1 ** 2 + p.lc2 ** 2 + 2 * p.l1 * p.lc2 * c2)
    h = p.m2 * p.l1 * p.lc2 * s2
    cor = ca.vertcat(-h * (2 * dq1 * dq2 + dq2 ** 2), h * dq1 ** 2)
    s1, s12 = ca.sin(q1), ca.sin(q1 + q2)
    grav = p.g * ca.vertcat((p.m1 * p.lc1 + p.m2 * p.l1) * s1 + p.m2 * p.lc2 * s12, p.m2 * p.lc2 * s12)
    gam = ca.sqrt(a.B ** 2 + a.C ** 2 - 2 * a.B * a.C * ca.cos(qm1 - q2))
    F = a.kappa * (gam + a.rd * qm2 - (a.C - a.B))
    tau = a.B * a.C * ca.sin(qm1 - q2) / gam * F
    rhs = ca.vertcat(0, tau) - cor - grav - ca.vertcat(p.d1 * dq1, p.d2 * dq2)
    det = m11 * m22 - m12 ** 2
    ddq = ca.vertcat(m22 * rhs[0] - m12 * rhs[1], -m12 * rhs[0] + m11 * rhs[1]) / det
    al = ca.vertcat(a.alpha1, a.alpha2)
    ddqm = al ** 2 * (u - x[4:6]) - 2 * al * x[6:8]
    f = ca.Function("f", [x, u], [ca.vertcat(dq1, dq2, ddq, dqm1, dqm2, ddqm)])
    Ffun = ca.Function("F", [x], [F])
    return f, Ffun


def run_ipopt(opti, verbose=False, max_iter=3000, repeats=0):
    """Solve ``opti`` with IPOPT; returns ``(solution or last iterate, status, solve_s,
    first_s)``.

    ``first_s`` is the first ``opti.solve()``: CasADi builds the NLP solver's functions
    (its derivatives' expression graphs, the compilation of this peer) and IPOPT solves.
    ``solve_s`` is the median of ``repeats`` further solves of the built problem from the
    same initial guess (Opti keeps the initial values it was given; a re-solve that takes
    another number of iterations is refused, it would not be the same solve): the peer's
    time after its setup, as stiffopt's times are after compilation. With ``repeats = 0``
    it is ``first_s``, setup included."""
    opti.solver("ipopt", {"ipopt.print_level": 5 if verbose else 0, "print_time": False,
                          "ipopt.max_iter": max_iter, "ipopt.tol": 1e-8})

    def once():
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
            status = "Solve_Succeeded"
        except RuntimeError:
            sol = opti.debug
            status = opti.stats().get("return_status", "failed")
        return sol, status, time.perf_counter() - t0, int(opti.stats()["iter_count"])

    sol, status, first_s, iters = once()
    times = []
    for _ in range(repeats):
        sol, again, elapsed, it = once()
        if (again, it) != (status, iters):
            raise RuntimeError(f"IPOPT's re-solve from the same guess ended {again} after {it} "
                               f"iterations, the first solve {status} after {iters}")
        times.append(elapsed)
    return sol, status, float(np.median(times)) if times else first_s, first_s


def solve(N=400, fixed_stiffness=False, T0=0.8, u2_0=0.3, d_target=0.46, verbose=False,
          d_start=0.42, repeats=0):
    import casadi as ca
    import jax.numpy as jnp

    import stiffopt  # noqa: F401
    from stiffopt.experiments import brachiation as bx
    from stiffopt.models import brachiator as br
    from stiffopt.models import maccepa as mc
    robot, act = br.BrachiatorParams(), mc.MaccepaParams()
    f, Ffun = casadi_dynamics(ca, robot, act)
    rng = np.random.default_rng(0)
    err = 0.0
    for _ in range(5):
        xr, ur = rng.normal(size=8), rng.normal(size=2)
        err = max(err, float(np.max(np.abs(np.asarray(f(xr, ur)).ravel() - np.asarray(
            br.dynamics(jnp.asarray(xr), jnp.asarray(ur), robot, act))))))
    t_setup = time.perf_counter()
    opti = ca.Opti()
    X = opti.variable(8, N + 1)
    U1 = opti.variable(1, N)
    T = opti.variable()
    u2c = opti.variable() if fixed_stiffness else None
    U2 = ca.repmat(u2c, 1, N) if fixed_stiffness else opti.variable(1, N)
    dt = T / N
    x0 = br.initial_state(d_start, robot, act)
    J = 0
    for k in range(N):
        xk, uk = X[:, k], ca.vertcat(U1[k], U2[k])
        k1 = f(xk, uk)
        k2 = f(xk + dt / 2 * k1, uk)
        k3 = f(xk + dt / 2 * k2, uk)
        k4 = f(xk + dt * k3, uk)
        opti.subject_to(X[:, k + 1] == xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
        J += dt * (1e-4 * (uk[0] ** 2 + uk[1] ** 2) + 0.01 * Ffun(xk) ** 2)
    xe = X[:, N]
    q1, q12, dq1, dq12 = xe[0], xe[0] + xe[1], xe[2], xe[2] + xe[3]
    y = ca.vertcat(robot.l1 * ca.sin(q1) + robot.l2 * ca.sin(q12) - d_target,
                   -robot.l1 * ca.cos(q1) - robot.l2 * ca.cos(q12),
                   robot.l1 * ca.cos(q1) * dq1 + robot.l2 * ca.cos(q12) * dq12,
                   robot.l1 * ca.sin(q1) * dq1 + robot.l2 * ca.sin(q12) * dq12)
    J += 1e4 * (y[0] ** 2 + y[1] ** 2) + 10 * (y[2] ** 2 + y[3] ** 2)
    if fixed_stiffness:
        opti.subject_to(X[:, 0] == ca.vertcat(*[x0[i] if i != 5 else u2c for i in range(8)]))
        opti.subject_to(opti.bounded(0, u2c, np.pi / 2))
        opti.set_initial(u2c, u2_0)
    else:
        opti.subject_to(X[:, 0] == x0)
        opti.subject_to(opti.bounded(0, U2, np.pi / 2))
    opti.subject_to(opti.bounded(-np.pi / 2, U1, np.pi / 2))
    opti.subject_to(opti.bounded(0.2, T, 3.2))
    opti.minimize(J)
    # same initial guess as stiffopt: u = 0 (u2 = u2_0 if fixed), rolled out at T0
    prob = bx.swing_problem(d_start=d_start, d_target=d_target, N=N, T=T0,
                            fixed_stiffness=fixed_stiffness, u2=u2_0)
    xs = np.asarray(stiffopt.rollout(prob, prob.data(), (jnp.zeros((N, prob.control_dim)),))[0])
    opti.set_initial(X, xs.T)
    opti.set_initial(T, T0)
    opti.set_initial(U1, 0.0)
    if not fixed_stiffness:
        opti.set_initial(U2, 0.0)
    t_setup = time.perf_counter() - t_setup
    sol, status, elapsed, first_s = run_ipopt(opti, verbose, repeats=repeats)
    return {"J": float(sol.value(J)), "T": float(sol.value(T)), "solve_s": elapsed,
            "first_s": first_s, "setup_s": t_setup, "status": status, "iterations": int(opti.stats()["iter_count"]),
            "u2": float(sol.value(u2c)) if fixed_stiffness else None, "model_max_diff": err}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=400)
    ap.add_argument("--fixed-stiffness", action="store_true")
    ap.add_argument("--verbose", action="store_true")
    a = ap.parse_args()
    print(solve(a.N, a.fixed_stiffness, verbose=a.verbose))
