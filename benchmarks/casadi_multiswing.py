"""CasADi + IPOPT peer for the multi-phase brachiation (Sect. 5.2) with free T1, T2, Tf.

Direct multiple shooting over the three phases with the phase durations as decision
variables: the same two subsystems (hand 1 / flipped hand 2), handhold map between the
phases, via-point and terminal costs, soft joint-limit penalty on the swing-up, time
cost ``w_T T1``, the same RK4 discretization with the same N per phase as stiffopt, the same
duration bounds (nominal/4 ... 4 nominal) and the same initial guess: the controls of the
fixed-time multi-phase solution (stiffopt's initialization chain) and the states they
roll out. The CasADi model is checked against stiffopt's JAX model at random states.

    python benchmarks/casadi_multiswing.py [--dt 0.01]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))


def solve(mp, u_guess, x_guess, verbose=False, max_iter=3000):
    """IPOPT on the multi-swing problem ``mp`` from controls ``u_guess`` (per phase) and
    states ``x_guess`` (per phase, ``(N_j+1, 8)``)."""
    import casadi as ca
    import jax.numpy as jnp

    from casadi_swing import casadi_dynamics, run_ipopt
    from stiffopt.experiments import multiswing as ms
    from stiffopt.models import brachiator as br
    p = mp.params
    robots = [p["robot"], p["robot_flipped"], p["robot"]]
    act = p["act"]
    fs = [casadi_dynamics(ca, r, act) for r in robots]
    rng = np.random.default_rng(0)
    err = 0.0
    for j in range(3):
        for _ in range(3):
            xr, ur = rng.normal(size=8), rng.normal(size=2)
            ref = np.asarray(br.dynamics(jnp.asarray(xr), jnp.asarray(ur), robots[j], act))
            err = max(err, float(np.max(np.abs(np.asarray(fs[j][0](xr, ur)).ravel() - ref))))
    R1, R2 = np.asarray(p["R1"]), float(p["R2"])
    Q = np.asarray(p["Q"])
    d = np.asarray(p["d"])
    w_q, q2_max, w_T = float(p["w_q"]), float(p["q2_max"]), float(p["w_T"])
    lo_u, hi_u = mp.bounds()
    nominal = mp.durations
    t_setup = time.perf_counter()
    opti = ca.Opti()
    tau = opti.variable(3)
    J = w_T * tau[0]
    Xs, Us = [], []
    x_prev_end = None
    for j in range(3):
        N = mp.num_steps[j]
        X = opti.variable(8, N + 1)
        U = opti.variable(2, N)
        Xs.append(X)
        Us.append(U)
        f, Ff = fs[j]
        dt = tau[j] / N
        if j == 0:
            opti.subject_to(X[:, 0] == np.asarray(mp.x0))
        else:
            xm = x_prev_end
            opti.subject_to(X[:, 0] == ca.vertcat(xm[0] + xm[1] - np.pi, -xm[1], 0, 0, -xm[4],
                                                  xm[5], -xm[6], xm[7]))
        for k in range(N):
            xk, uk = X[:, k], U[:, k]
            k1 = f(xk, uk)
            k2 = f(xk + dt / 2 * k1, uk)
            k3 = f(xk + dt / 2 * k2, uk)
            k4 = f(xk + dt * k3, uk)
            opti.subject_to(X[:, k + 1] == xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
            h = R1[0] * uk[0] ** 2 + R1[1] * uk[1] ** 2 + R2 * Ff(xk) ** 2
            if j == 0:
                h = h + w_q * ca.fmax(ca.fabs(xk[1]) - q2_max, 0) ** 2
            J += dt * h
        xe = X[:, N]
        r = robots[j]
        q1, q12, dq1, dq12 = xe[0], xe[0] + xe[1], xe[2], xe[2] + xe[3]
        y = ca.vertcat(r.l1 * ca.sin(q1) + r.l2 * ca.sin(q12) - d[j],
                       -r.l1 * ca.cos(q1) - r.l2 * ca.cos(q12),
                       r.l1 * ca.cos(q1) * dq1 + r.l2 * ca.cos(q12) * dq12,
                       r.l1 * ca.sin(q1) * dq1 + r.l2 * ca.sin(q12) * dq12)
        J += sum(Q[i] * y[i] ** 2 for i in range(4))
        x_prev_end = xe
        opti.subject_to(opti.bounded(lo_u[0], U[0, :], hi_u[0]))
        opti.subject_to(opti.bounded(lo_u[1], U[1, :], hi_u[1]))
        opti.set_initial(U, np.asarray(u_guess[j]).T)
        opti.set_initial(X, np.asarray(x_guess[j]).T)
    opti.subject_to(opti.bounded(nominal / 4, tau, 4 * nominal))
    opti.set_initial(tau, nominal)
    opti.minimize(J)
    t_setup = time.perf_counter() - t_setup
    sol, status, elapsed, _ = run_ipopt(opti, verbose, max_iter)   # setup included
    durations = np.asarray(sol.value(tau), dtype=float).ravel()
    xs = [np.asarray(sol.value(X)).T for X in Xs]
    errors = ms.grasp_errors(xs, mp)
    return {"J": float(sol.value(J)), "durations": durations.tolist(),
            "T_switch": np.cumsum(durations)[:2].tolist(), "T_f": float(durations.sum()),
            "solve_s": elapsed, "setup_s": t_setup, "status": status,
            "iterations": int(opti.stats()["iter_count"]), "grasp_errors_m": errors,
            "model_max_diff": err}


def compare(dt=0.01, verbose=False):
    """stiffopt's temporal solve and IPOPT from the same fixed-time multi-phase solution."""
    import stiffopt as so
    from stiffopt.experiments import multiswing as ms
    mp, _, multi = ms.solve_chain(dt, ms.W_Q)
    temporal = ms.temporal_options(8 if dt >= 0.01 else 15)
    t0 = time.perf_counter()
    ours = so.solve_spatiotemporal(mp, [np.asarray(u) for u in multi.u], temporal=temporal,
                                   options=ms.SOLVER_OPTIONS)
    ours_s = time.perf_counter() - t0
    peer = solve(mp, multi.u, multi.x, verbose=verbose)
    return {"name": f"multiswing_free_T_dt{1e3 * dt:g}ms", "peer": "casadi+ipopt",
            "ours_s": ours_s, "peer_s": peer["solve_s"], "ratio": peer["solve_s"] / ours_s,
            "ours_J": ours.cost, "peer_J": peer["J"],
            "ours_T_switch": ours.switching_times.tolist(), "ours_T_f": ours.final_time,
            "peer_T_switch": peer["T_switch"], "peer_T_f": peer["T_f"],
            "ours_grasp_errors_m": ms.grasp_errors(ours, mp),
            "peer_grasp_errors_m": peer["grasp_errors_m"], "ours_status": ours.status.name,
            "peer_status": peer["status"], "peer_iterations": peer["iterations"],
            "ours_inner_iterations": ours.iterations,
            "ours_outer_iterations": ours.info.get("outer_iterations"),
            "peer_setup_s": peer["setup_s"], "model_max_diff": peer["model_max_diff"],
            "note": "ours_s includes compilation of the temporal step (first call)"}


def compare_rule(dt=0.01, verbose=False):
    """stiffopt as ``reproduce multiswing`` chooses its temporal result (one start per
    swing-up duration of ``TEMPORAL_STARTS`` and the nominal one, 40 outer iterations each,
    the lowest-J capped one continued, the lowest J that converged: the robustness study's
    plan) against IPOPT from the nominal times, both from the fixed-time multi-phase
    solution; each wall time includes its first call."""
    from stiffopt.experiments import multiswing as ms
    mp, _, multi = ms.solve_chain(dt, ms.W_Q)
    t0 = time.perf_counter()
    sols = ms.timing_candidates(mp, multi, ms.TEMPORAL_STARTS, ms.OUTER_CAP)
    name = ms.pick_result(sols)
    ours_s = time.perf_counter() - t0
    ours = sols[name]
    peer = solve(mp, multi.u, multi.x, verbose=verbose)
    return {"name": f"multiswing_free_T_dt{1e3 * dt:g}ms_experiment_rule", "peer": "casadi+ipopt",
            "ours_s": ours_s, "peer_s": peer["solve_s"], "ratio": peer["solve_s"] / ours_s,
            "ours_J": ours.cost, "peer_J": peer["J"], "ours_start": name,
            "ours_status": ours.status.name, "peer_status": peer["status"],
            "ours_T_switch": ours.switching_times.tolist(), "ours_T_f": ours.final_time,
            "peer_T_switch": peer["T_switch"], "peer_T_f": peer["T_f"],
            "peer_iterations": peer["iterations"],
            "ours_runs": {n: {"J": s.cost, "status": s.status.name,
                              "outer_iterations": s.info.get("outer_iterations"),
                              "inner_iterations": s.iterations} for n, s in sols.items()}}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--rule", action="store_true",
                    help="stiffopt as reproduce multiswing picks its result (compare_rule)")
    a = ap.parse_args()
    print((compare_rule if a.rule else compare)(a.dt, a.verbose))
