"""Crocoddyl peer: the same fixed-time problems in stiffopt and in Crocoddyl's C++ models.

Only C++ action models are used on the Crocoddyl side (no Python callbacks), so the
comparison measures C++ against JAX:

(a) ``ActionModelLQR`` with nx = 8, nu = 2: ``x+ = A x + B u``, cost
    ``0.5 x'Qx + 0.5 u'Ru`` per node and ``0.5 x'Qx`` at the end; in stiffopt the same LQ
    problem as a one-phase problem with Euler steps of length 1 (``f = (A - I) x + B u``).
(b) the double pendulum of ``example-robot-data``: ``ActuationModelFull``,
    ``DifferentialActionModelFreeFwdDynamics``, ``IntegratedActionModelEuler`` and
    ``ResidualModelState`` / ``ResidualModelControl`` costs (C++), a swing-up from hanging
    to upright in T = 1 s. In stiffopt the dynamics are written in closed form (mass
    matrix, Coriolis and gravity terms of the planar two-link, as in stiffopt's brachiator),
    built from the numbers of the pinocchio model (masses, centres of mass, inertias, joint
    placements), and checked against pinocchio's ABA and against Crocoddyl's own
    differential model at random states before anything is timed. The rows
    ``double_pendulum_lagrangian_*`` use the same dynamics derived by autodiff from the
    Lagrangian instead (also checked against ABA): the local models then take third
    derivatives of it, which costs most of an iteration.
    Crocoddyl's Euler step is semi-implicit (``v+ = v + a dt``, ``q+ = q + v+ dt``); stiffopt
    uses the same step, written as the explicit Euler step of ``f = [v + a dt, a]``.

Both start from zero controls and the rolled-out states. Reported: iterations, final
cost, total solve time (median of repeats, after a warm-up that compiles stiffopt's
step) and time per iteration per node. An iteration is one pass of the solver's loop (local
models, backward pass, line search); Crocoddyl's ``iter`` counts one fewer on convergence
(it stops inside the pass after its last step), so its passes are ``iter + 1`` there. Crocoddyl's FDDP / BoxFDDP stop on their own
criterion (``th_stop``), stiffopt on its stationarity test (issue 15 item 1): the iteration counts are
each solver's own, the costs show whether they reached the same optimum.

    python benchmarks/crocoddyl_peer.py [--N 100 400] [--repeats 5]
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import stiffopt as so
from stiffopt.linalg import mm, solve_spd

T_PENDULUM = 1.0
W_X, W_U, W_XT = 1e-2, 1e-3, 1e3      # running state, running control, terminal state weights
U_LIM = 1.0                             # [N m], BoxFDDP / stiffopt box QP


def _median_time(fn, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


# --------------------------------------------------------------------------- (a) LQR

def lq_matrices(nx=8, nu=2, seed=0):
    """A stable random LQ problem: ``A`` = 0.99 x a random rotation (so that N = 400 steps
    of the zero-control rollout stay bounded for every nx), random ``B``, diagonal ``Q``."""
    rng = np.random.default_rng(seed)
    A = 0.99 * np.linalg.qr(rng.normal(size=(nx, nx)))[0]
    B = 0.1 * rng.normal(size=(nx, nu))
    Q = np.diag(rng.uniform(0.5, 2.0, nx))
    R = 0.1 * np.eye(nu)
    return A, B, Q, R, np.ones(nx)


def lq_dynamics(x, u, p):
    return mm(p["A"] - jnp.eye(p["A"].shape[0]), x) + mm(p["B"], u)


def lq_running(x, u, p):
    return 0.5 * x @ p["Q"] @ x + 0.5 * u @ p["R"] @ u


def lq_terminal(x, p):
    return 0.5 * x @ p["Q"] @ x


def lq_stiffopt(N, A, B, Q, R, x0):
    return so.HybridProblem([so.Phase(lq_dynamics, lq_running, N, float(N))], [], lq_terminal,
                            A.shape[0], B.shape[1], x0=x0, integrator="euler",
                            params={"A": A, "B": B, "Q": Q, "R": R})


def lq_crocoddyl(N, A, B, Q, R, x0):
    import crocoddyl
    nx, nu = B.shape
    z = (np.zeros((nx, nu)), np.zeros(nx), np.zeros(nx), np.zeros(nu))
    run = crocoddyl.ActionModelLQR(A, B, Q, R, *z)
    term = crocoddyl.ActionModelLQR(A, B, Q, R, *z)
    return _single_thread(crocoddyl.ShootingProblem(x0, [run] * N, term))


def _single_thread(shooting):
    """One thread, like stiffopt's compiled loop on this CPU (and no noise from oversubscribing
    a shared machine)."""
    if hasattr(shooting, "nthreads"):
        shooting.nthreads = 1
    return shooting


def check_lq(N, A, B, Q, R, x0, seed=2):
    """Difference of the two libraries' total cost of one random control sequence."""
    us = np.random.default_rng(seed).normal(size=(N, B.shape[1]))
    sp = lq_crocoddyl(N, A, B, Q, R, x0)
    xs = sp.rollout(list(us))
    c_croc = sp.calc(xs, list(us))
    prob = lq_stiffopt(N, A, B, Q, R, x0)
    c_ours = float(so.hybrid.total_cost(prob, prob.data(), (jnp.asarray(us),)))
    return abs(c_croc - c_ours) / abs(c_croc)


# ------------------------------------------------------------------ (b) double pendulum

_KEEP = []


def pendulum_numbers():
    """Masses, centres of mass, inertias about the joint axis and joint placements of the
    example-robot-data double pendulum (two revolute joints about x)."""
    import example_robot_data
    robot = example_robot_data.load("double_pendulum")
    _KEEP.append(robot)   # Crocoddyl's state holds the C++ model by reference: keep it alive
    model = robot.model
    names = [model.joints[i].shortname() for i in range(1, model.njoints)]
    if names != ["JointModelRX", "JointModelRX"]:
        raise RuntimeError(f"expected two RX joints, found {names}")
    for i in (1, 2):
        if not np.allclose(model.jointPlacements[i].rotation, np.eye(3)):
            raise RuntimeError("expected joint placements without rotation")
    return model, {
        "m": np.array([model.inertias[i].mass for i in (1, 2)]),
        "c": np.array([model.inertias[i].lever for i in (1, 2)]),
        "Ixx": np.array([model.inertias[i].inertia[0, 0] for i in (1, 2)]),
        "p": np.array([model.jointPlacements[i].translation for i in (1, 2)]),
        "g": float(-model.gravity.linear[2])}


def _rx(a):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _com_positions(q, P):
    R1 = _rx(q[0])
    R12 = mm(R1, _rx(q[1]))
    c1 = P["p"][0] + mm(R1, P["c"][0])
    c2 = P["p"][0] + mm(R1, P["p"][1]) + mm(R12, P["c"][1])
    return c1, c2


def lagrangian(q, dq, P):
    (c1, c2), (v1, v2) = jax.jvp(lambda qq: _com_positions(qq, P), (q,), (dq,))
    w1, w2 = dq[0], dq[0] + dq[1]
    T = 0.5 * (P["m"][0] * v1 @ v1 + P["m"][1] * v2 @ v2
               + P["Ixx"][0] * w1 ** 2 + P["Ixx"][1] * w2 ** 2)
    V = P["g"] * (P["m"][0] * c1[2] + P["m"][1] * c2[2])
    return T - V


def acceleration(q, dq, tau, P):
    """Euler-Lagrange equations by autodiff: ``M ddq = tau - (d/dq dL/ddq) dq + dL/dq``."""
    dL_ddq = jax.grad(lagrangian, 1)
    M = jax.jacfwd(dL_ddq, 1)(q, dq, P)
    C = jax.jacfwd(dL_ddq, 0)(q, dq, P)
    rhs = tau - mm(C, dq) + jax.grad(lagrangian, 0)(q, dq, P)
    return solve_spd(M, rhs)


def _yz(v):
    return v[..., 1], v[..., 2]


def closed_form_acceleration(q, dq, tau, P):
    """The same planar two-link dynamics in closed form (how a two-link model is written in
    stiffopt's brachiator): ``M(q) ddq + C(q, dq) dq + G(q) = tau`` with the joint
    placement ``p1`` of joint 2 and the centres of mass ``c1, c2`` in their link frames
    (their y-z components: the joints rotate about x), inertias about the centres of mass."""
    m1, m2 = P["m"][0], P["m"][1]
    I1, I2 = P["Ixx"][0], P["Ixx"][1]
    c1y, c1z = _yz(P["c"][0])
    ay, az = _yz(P["p"][1])
    by, bz = _yz(P["c"][1])
    s2, co2 = jnp.sin(q[1]), jnp.cos(q[1])
    alpha, gamma = ay * by + az * bz, az * by - ay * bz
    h = alpha * co2 + gamma * s2             # p1 . R(q2) c2
    D = m2 * (-alpha * s2 + gamma * co2)     # dM12/dq2
    cc1, cc2, pp = c1y ** 2 + c1z ** 2, by ** 2 + bz ** 2, ay ** 2 + az ** 2
    M22 = m2 * cc2 + I2
    M12 = M22 + m2 * h
    M11 = m1 * cc1 + I1 + m2 * (pp + cc2 + 2 * h) + I2
    Cdq = jnp.array([D * (2 * dq[0] * dq[1] + dq[1] ** 2), -D * dq[0] ** 2])
    s1, co1 = jnp.sin(q[0]), jnp.cos(q[0])
    s12, co12 = jnp.sin(q[0] + q[1]), jnp.cos(q[0] + q[1])
    g2 = P["g"] * m2 * (co12 * by - s12 * bz)
    g1 = P["g"] * (m1 * (co1 * c1y - s1 * c1z) + m2 * (co1 * ay - s1 * az)) + g2
    return solve_spd(jnp.array([[M11, M12], [M12, M22]]), tau - Cdq - jnp.array([g1, g2]))


def pendulum_dynamics(x, u, p):
    a = closed_form_acceleration(x[:2], x[2:], u, p["P"])
    return jnp.concatenate([x[2:] + p["dt"] * a, a])     # semi-implicit Euler via explicit


def pendulum_dynamics_lagrangian(x, u, p):
    """The same dynamics derived by autodiff from the Lagrangian (third derivatives of it in
    the local models): the slower way of writing them."""
    a = acceleration(x[:2], x[2:], u, p["P"])
    return jnp.concatenate([x[2:] + p["dt"] * a, a])


def pendulum_running(x, u, p):
    return 0.5 * p["w_x"] * x @ x + 0.5 * p["w_u"] * u @ u


def pendulum_terminal(x, p):
    return 0.5 * p["w_xT"] * x @ x


X0_PENDULUM = np.array([np.pi, 0.0, 0.0, 0.0])


def pendulum_stiffopt(N, P, bounded, lagrangian=False):
    lim = U_LIM if bounded else None
    f = pendulum_dynamics_lagrangian if lagrangian else pendulum_dynamics
    return so.HybridProblem(
        [so.Phase(f, pendulum_running, N, T_PENDULUM)], [], pendulum_terminal,
        4, 2, x0=X0_PENDULUM, integrator="euler",
        u_min=None if lim is None else -lim, u_max=lim,
        params={"P": {k: jnp.asarray(v) for k, v in P.items()}, "dt": T_PENDULUM / N,
                "w_x": W_X, "w_u": W_U, "w_xT": W_XT})


def pendulum_crocoddyl(N, model, bounded):
    import crocoddyl
    state = crocoddyl.StateMultibody(model)
    act = crocoddyl.ActuationModelFull(state)

    def costs(terminal):
        cm = crocoddyl.CostModelSum(state, act.nu)
        xres = crocoddyl.ResidualModelState(state, np.zeros(4), act.nu)
        if terminal:
            cm.addCost("x", crocoddyl.CostModelResidual(state, xres), W_XT)
        else:
            cm.addCost("x", crocoddyl.CostModelResidual(state, xres), W_X)
            cm.addCost("u", crocoddyl.CostModelResidual(
                state, crocoddyl.ResidualModelControl(state, act.nu)), W_U)
        return cm

    dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, act, costs(False))
    dam_t = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, act, costs(True))
    run = crocoddyl.IntegratedActionModelEuler(dam, T_PENDULUM / N)
    term = crocoddyl.IntegratedActionModelEuler(dam_t, 0.0)
    if bounded:
        run.u_lb, run.u_ub = -U_LIM * np.ones(2), U_LIM * np.ones(2)
    return _single_thread(crocoddyl.ShootingProblem(X0_PENDULUM.copy(), [run] * N, term)), run, dam


def check_pendulum(model, P, N=100, samples=20):
    """Largest differences of the JAX model from pinocchio's ABA, from Crocoddyl's
    differential model and of one Euler step from Crocoddyl's integrated model."""
    import pinocchio
    data = model.createData()
    prob, run, dam = pendulum_crocoddyl(N, model, False)
    dd, rd = dam.createData(), run.createData()
    p = pendulum_stiffopt(N, P, False).data().params
    F = jax.jit(so.hybrid.discrete_step(pendulum_dynamics, "euler"))
    rng = np.random.default_rng(1)
    e_aba = e_croc = e_step = e_lag = 0.0
    for _ in range(samples):
        q, v, tau = rng.uniform(-3, 3, 2), rng.normal(size=2), rng.normal(size=2)
        args = (jnp.asarray(q), jnp.asarray(v), jnp.asarray(tau), p["P"])
        a = np.asarray(closed_form_acceleration(*args))
        e_lag = max(e_lag, np.max(np.abs(np.asarray(acceleration(*args))
                                         - pinocchio.aba(model, data, q, v, tau))))
        e_aba = max(e_aba, np.max(np.abs(a - pinocchio.aba(model, data, q, v, tau))))
        x = np.concatenate([q, v])
        dam.calc(dd, x, tau)
        e_croc = max(e_croc, np.max(np.abs(a - dd.xout)))
        run.calc(rd, x, tau)
        xn = np.asarray(F(jnp.asarray(x), jnp.asarray(tau), T_PENDULUM / N, p))
        e_step = max(e_step, np.max(np.abs(xn - rd.xnext)))
    return {"aba": float(e_aba), "crocoddyl_xout": float(e_croc), "euler_step": float(e_step),
            "lagrangian_aba": float(e_lag)}


# ------------------------------------------------------------------------- timing

def time_stiffopt(prob, repeats, max_iter=500):
    opts = so.ILQROptions(max_iter=max_iter, tol=1e-10)
    u0 = np.zeros((prob.num_steps[0], prob.control_dim))
    so.solve(prob, u0, options=opts)                      # compile
    t, sol = _median_time(lambda: so.solve(prob, u0, options=opts), repeats)
    return {"s": t, "iterations": sol.iterations, "J": sol.cost, "status": sol.status.name}


def time_crocoddyl(shooting, solver_name, repeats, max_iter=500):
    import crocoddyl
    N = shooting.T
    us0 = [np.zeros(m.nu) for m in shooting.runningModels]
    xs0 = shooting.rollout(us0)

    def run():
        s = getattr(crocoddyl, solver_name)(shooting)
        s.th_stop = 1e-12
        s.solve(xs0, us0, max_iter, False)
        return s

    t, s = _median_time(run, repeats)
    converged = s.stop < s.th_stop
    # Crocoddyl's solve returns from inside iteration ``iter`` once converged (its stopping
    # test comes after that iteration's backward pass and line search): iter + 1 passes of
    # its loop ran, the count that matches stiffopt's iterations (one backward pass each)
    return {"s": t, "iterations": int(s.iter), "J": float(s.cost),
            "passes": int(s.iter) + 1 if converged else int(s.iter),
            "status": "converged" if converged else f"stop {s.stop:.2e}"}


def entries(Ns=(100, 400), repeats=5):
    out = []
    A, B, Q, R, x0 = lq_matrices()
    rel = check_lq(100, A, B, Q, R, x0)
    print(f"LQ problem check: relative difference of the cost of random controls {rel:.2e}")
    if rel > 1e-10:
        raise RuntimeError(f"LQ problems differ ({rel})")
    for N in Ns:
        ours = time_stiffopt(lq_stiffopt(N, A, B, Q, R, x0), repeats)
        for solver in ("SolverDDP", "SolverFDDP"):
            peer = time_crocoddyl(lq_crocoddyl(N, A, B, Q, R, x0), solver, repeats)
            out.append(_entry(f"lqr_nx8_nu2_N{N}", f"crocoddyl {solver}", N, ours, peer))
    model, P = pendulum_numbers()
    check = check_pendulum(model, P)
    print(f"double pendulum model check (max abs diff): {check}")
    if max(check.values()) > 1e-8:
        raise RuntimeError(f"double pendulum models differ: {check}")
    for N in Ns:
        for bounded, solver in ((False, "SolverFDDP"), (True, "SolverBoxFDDP")):
            ours = time_stiffopt(pendulum_stiffopt(N, P, bounded), repeats)
            peer = time_crocoddyl(pendulum_crocoddyl(N, model, bounded)[0], solver, repeats)
            nm = f"double_pendulum{'_bounded' if bounded else ''}_N{N}"
            out.append({**_entry(nm, f"crocoddyl {solver}", N, ours, peer),
                        "model_check": check})
        ours = time_stiffopt(pendulum_stiffopt(N, P, False, lagrangian=True), repeats)
        peer = time_crocoddyl(pendulum_crocoddyl(N, model, False)[0], "SolverFDDP", repeats)
        out.append({**_entry(f"double_pendulum_lagrangian_N{N}", "crocoddyl SolverFDDP", N, ours,
                             peer), "model_check": check})
    return out


def state_dimension(dims=(2, 4, 8, 16, 32), N=400, repeats=5, nu=2):
    """Time per iteration against the state dimension: LQ problems of growing n."""
    out = []
    for nx in dims:
        A, B, Q, R, x0 = lq_matrices(nx, nu)
        ours = time_stiffopt(lq_stiffopt(N, A, B, Q, R, x0), repeats)
        peer = time_crocoddyl(lq_crocoddyl(N, A, B, Q, R, x0), "SolverDDP", repeats)
        out.append(_entry(f"lqr_nx{nx}_nu{nu}_N{N}", "crocoddyl SolverDDP", N, ours, peer))
    return out


def _entry(name, peer, N, ours, theirs):
    def per(r):   # per pass of the solver's loop (one backward pass each), per node
        return r["s"] / max(r.get("passes", r["iterations"]), 1) / N * 1e6
    return {"name": name, "peer": peer, "ours_s": ours["s"], "peer_s": theirs["s"],
            "ratio": theirs["s"] / ours["s"], "ours_J": ours["J"], "peer_J": theirs["J"],
            "ours_iterations": ours["iterations"], "peer_iterations": theirs["iterations"],
            "peer_loop_passes": theirs["passes"],
            "ours_per_iter_node_us": per(ours), "peer_per_iter_node_us": per(theirs),
            "per_iter_node_ratio": per(theirs) / per(ours),
            "ours_status": ours["status"], "peer_status": theirs["status"]}


def table(rows):
    head = (f"{'problem':<32} {'peer':<24} {'passes ours/peer':>16} {'J ours':>12} {'J peer':>12} "
            f"{'solve ours/peer [ms]':>21} {'us/iter/node ours/peer':>23}")
    lines = [head]
    for e in rows:
        lines.append(f"{e['name']:<32} {e['peer']:<24} {e['ours_iterations']:>7d}/{e['peer_loop_passes']:<7d} "
                     f"{e['ours_J']:12.6g} {e['peer_J']:12.6g} "
                     f"{1e3 * e['ours_s']:10.2f}/{1e3 * e['peer_s']:<10.2f} "
                     f"{e['ours_per_iter_node_us']:11.2f}/{e['peer_per_iter_node_us']:<11.2f}")
    return lines


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, nargs="+", default=[100, 400])
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    rows = entries(tuple(a.N), a.repeats) + state_dimension(N=max(a.N), repeats=a.repeats)
    print("\n".join(table(rows)))
