"""iLQR with jumps (eqs. 12-27): exact on LQ problems, control limits, failures."""
import re

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import stiffopt as so
from lq import dense_quadratic, f0, h, phi, random_params, switched_problem

ONE_STEP = so.ILQROptions(max_iter=1, mu_init=0.0)


def kkt_solution(A, B, Q, R, q, Qf, xf, x0, N, dt):
    """Direct solve of the KKT system of the discrete LQ problem in (X, U)."""
    n, m = B.shape
    nz = (N + 1) * n + N * m
    H = np.zeros((nz, nz))
    c = np.zeros(nz)
    xi = lambda k: slice(k * n, (k + 1) * n)  # noqa: E731
    ui = lambda k: slice((N + 1) * n + k * m, (N + 1) * n + (k + 1) * m)  # noqa: E731
    for k in range(N):
        H[xi(k), xi(k)] += 2 * dt * Q
        c[xi(k)] += dt * q
        H[ui(k), ui(k)] += 2 * dt * R
    H[xi(N), xi(N)] += 2 * Qf
    c[xi(N)] += -2 * Qf @ xf
    Aeq = np.zeros(((N + 1) * n, nz))
    beq = np.zeros((N + 1) * n)
    Aeq[:n, xi(0)] = np.eye(n)
    beq[:n] = x0
    Ad, Bd = np.eye(n) + dt * A, dt * B
    for k in range(N):
        r = slice((k + 1) * n, (k + 2) * n)
        Aeq[r, xi(k + 1)] = np.eye(n)
        Aeq[r, xi(k)] = -Ad
        Aeq[r, ui(k)] = -Bd
    K = np.block([[H, Aeq.T], [Aeq, np.zeros((Aeq.shape[0],) * 2)]])
    z = np.linalg.solve(K, np.concatenate([-c, beq]))
    return z[(N + 1) * n:(N + 1) * n + N * m].reshape(N, m)


def test_one_iteration_solves_lq_exactly_against_kkt():
    rng = np.random.default_rng(1)
    n, m, N, T = 3, 2, 12, 1.2
    p = random_params(rng, n, m)
    x0 = rng.normal(size=n)
    prob = so.HybridProblem([so.Phase(f0, h, N, T)], [], phi, n, m, x0=x0,
                            params={k: jnp.asarray(v) for k, v in p.items()})
    for seed in range(3):
        u_init = np.random.default_rng(seed).normal(size=(N, m)) * 3
        sol = so.solve(prob, u_init, options=ONE_STEP)
        U = kkt_solution(p["A0"], p["B0"], p["Q"], p["R"], p["q"], p["Qf"], p["xf"], x0, N, T / N)
        np.testing.assert_allclose(sol.u[0], U, rtol=1e-8, atol=1e-9)


def test_switched_lq_with_jump_and_via_point_matches_dense_qp():
    """Eqs. 25-26: one iteration from any guess equals the dense QP optimum."""
    rng = np.random.default_rng(2)
    n, m = 3, 2
    prob = switched_problem(random_params(rng, n, m), rng.normal(size=n))
    Hd, gd, _, J = dense_quadratic(prob)
    U = -np.linalg.solve(Hd, gd)
    sol = so.solve(prob, rng.normal(size=(sum(prob.num_steps), m)), options=ONE_STEP)
    np.testing.assert_allclose(np.concatenate(sol.u).ravel(), U, rtol=1e-7, atol=1e-8)
    assert sol.cost == pytest.approx(float(J(jnp.asarray(U))), rel=1e-10)
    # the cost breakdown adds up and the via-point term is charged before the jump
    t = sol.cost_terms
    assert t["terminal"] + sum(t["via"]) + sum(t["running"]) + t["duration"] == \
        pytest.approx(sol.cost, rel=1e-12)
    xv = np.asarray(prob.params["xv"])
    e = sol.x[0][-1] - xv
    assert t["via"][0] == pytest.approx(float(e @ np.asarray(prob.params["Qv"]) @ e), rel=1e-10)


def test_control_bounds_are_exact_and_match_bounded_qp():
    rng = np.random.default_rng(3)
    n, m = 3, 2
    p = random_params(rng, n, m)
    x0 = 3 * rng.normal(size=n)
    lo, hi = np.array([-0.3, -0.2]), np.array([0.25, 0.4])
    prob = switched_problem(p, x0, u_min=lo, u_max=hi)
    Hd, gd, _, _ = dense_quadratic(switched_problem(p, x0))
    L = np.linalg.cholesky(Hd)
    nsteps = sum(prob.num_steps)
    ref = lsq_linear(L.T, -np.linalg.solve(L, gd), bounds=(np.tile(lo, nsteps),
                     np.tile(hi, nsteps)), method="bvls", tol=1e-14)
    sol = so.solve(prob, options=so.ILQROptions(tol=1e-13, max_iter=100))
    U = np.concatenate(sol.u)
    assert np.all(U >= lo) and np.all(U <= hi)
    active = np.isclose(ref.x, np.tile(lo, nsteps)) | np.isclose(ref.x, np.tile(hi, nsteps))
    assert active.sum() >= 3, "the test needs active bounds"
    np.testing.assert_allclose(U.ravel(), ref.x, atol=1e-6)
    # gains of clamped controls are zero (control-limited DDP)
    for j in range(2):
        at_bound = np.isclose(sol.u[j], lo) | np.isclose(sol.u[j], hi)
        assert np.allclose(sol.gains[j][at_bound], 0.0)


def blowup(x, u, p):
    return jnp.where(x[0] > p["limit"], jnp.nan, 1.0) * jnp.array([x[1], u[0]])


def quad(x, u, p):
    return u @ u


def far(x, p):
    return 100.0 * ((x[0] - 3.0) ** 2 + x[1] ** 2)


def test_nan_dynamics_give_clean_status_and_finite_result():
    prob = so.HybridProblem([so.Phase(blowup, quad, 30, 1.0)], [], far, 2, 1,
                            x0=np.zeros(2), params={"limit": jnp.asarray(1.0)})
    sol = so.solve(prob)  # the optimum lies beyond the NaN region: steps into it are rejected
    # (STALLED: steps ever shorter at the edge of the NaN region, the end of a minimum at a
    # jump of the cost; the short-step regularization reaches it in 24 iterations)
    assert sol.status in (so.Status.CONVERGED, so.Status.LINE_SEARCH_FAILED,
                          so.Status.MAX_ITERATIONS, so.Status.STALLED)
    assert np.isfinite(sol.cost)
    # (these finiteness checks can fail only once non-finite values are no longer repaired
    # silently, issue 14 item 1; test_nonfinite_gains_are_a_status_not_zeros below)
    assert all(np.all(np.isfinite(a)) for a in sol.x + sol.u + sol.gains)
    # no bounds: every node has a true (non-zero) feedback gain, none was zeroed
    assert np.all(np.abs(sol.gains[0]).sum(axis=(1, 2)) > 0)
    assert np.max(sol.x[0][:-1, 0]) <= 1.0  # dynamics never evaluated in the NaN region
    # an initial guess that already blows up: a NON_FINITE status saying so
    bad = so.solve(prob, np.full(1, 50.0))
    assert bad.status == so.Status.NON_FINITE
    assert "not finite" in bad.message


def kinked(x, u, p):
    """Finite values, NaN derivative at x[0] = 0 (d sqrt(x^2)/dx = x / |x|)."""
    return jnp.array([x[1], u[0] + 0.0 * jnp.sqrt(x[0] ** 2)])


def test_nonfinite_gains_are_a_status_not_zeros():
    """Rollout and cost are finite but the dynamics' Jacobian is NaN at x[0] = 0 (the
    start): the returned law must not be a silent zero gain."""
    prob = so.HybridProblem([so.Phase(kinked, quad, 20, 1.0)], [], far, 2, 1,
                            x0=np.zeros(2), params={"limit": jnp.asarray(1.0)})
    sol = so.solve(prob)
    assert np.isfinite(sol.cost)
    assert sol.status == so.Status.NON_FINITE, (sol.status, sol.message)
    assert re.search(r"phase 0\b.*node \d+", sol.message), sol.message


def _valid(**kw):
    base = dict(phases=[so.Phase(f0, h, 5, 1.0)], transitions=[], terminal_cost=phi,
                state_dim=3, control_dim=2, x0=np.zeros(3),
                params={k: jnp.asarray(v) for k, v in
                        random_params(np.random.default_rng(0), 3, 2).items()})
    base.update(kw)
    return so.HybridProblem(**base)


@pytest.mark.parametrize("kw, match", [
    (dict(x0=np.zeros(4)), "x0"),
    (dict(x0=np.array([0.0, np.nan, 0.0])), "x0"),
    (dict(x0=np.array([0.0, np.inf, 0.0])), "x0"),
    (dict(state_dim=4, x0=np.zeros(4)), "dynamics"),
    (dict(transitions=[so.Transition()]), "transitions"),
    (dict(phases=[so.Phase(f0, h, 5, 1.0), so.Phase(f0, h, 5, 1.0)]), "transitions"),
    (dict(phases=[so.Phase(f0, h, 0, 1.0)]), "num_steps"),
    (dict(phases=[so.Phase(f0, h, 2.5, 1.0)]), "num_steps"),
    (dict(phases=[so.Phase(f0, h, 5, -1.0)]), "duration"),
    (dict(phases=[so.Phase(f0, h, 5, float("nan"))]), "duration"),
    (dict(u_min=np.array([1.0, 0.0]), u_max=np.array([0.0, 1.0])), "u_min"),
    (dict(u_min=np.zeros(3)), "u_min"),
    (dict(integrator="midpoint"), "integrator"),
    (dict(terminal_cost=lambda x, p: x), "terminal_cost"),
    (dict(phases=[]), "phases"),
    (dict(control_dim=0), "control_dim"),
])
def test_invalid_problems_raise_named_value_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        _valid(**kw)


def test_invalid_initial_guess_and_options():
    prob = _valid()
    with pytest.raises(ValueError, match="u_init"):
        so.solve(prob, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="u_init"):
        so.solve(prob, np.full((5, 2), np.nan))
    with pytest.raises(ValueError, match="max_iter"):
        so.solve(prob, options=so.ILQROptions(max_iter=0))
    with pytest.raises(ValueError, match="durations"):
        so.solve(prob, durations=[-1.0])


def test_changing_numbers_does_not_recompile():
    from stiffopt import solver
    rng = np.random.default_rng(5)
    prob = switched_problem(random_params(rng, 3, 2), rng.normal(size=3))
    so.solve(prob, options=ONE_STEP)
    before = solver.jit_chunk._cache_size()
    for s in range(3):
        p2 = {k: jnp.asarray(v) for k, v in random_params(np.random.default_rng(s), 3, 2).items()}
        so.solve(prob.replace(params=p2, x0=rng.normal(size=3)), durations=[0.5 + s, 0.9],
                 options=so.ILQROptions(max_iter=2, tol=1e-3 * (s + 1)))
    assert solver.jit_chunk._cache_size() == before


def test_python_floats_and_arrays_share_compiled_code():
    from stiffopt import solver
    rng = np.random.default_rng(6)
    p = random_params(rng, 3, 2)
    prob = switched_problem(p, rng.normal(size=3))
    so.solve(prob, options=ONE_STEP)
    before = solver.jit_chunk._cache_size()
    p2 = {k: np.asarray(v) for k, v in p.items()}   # NumPy instead of JAX arrays
    p2["Qv"] = np.asarray(p["Qv"], dtype=np.float32) * 2.0  # and float32: normalized
    so.solve(prob.replace(params=p2), options=ONE_STEP)
    assert solver.jit_chunk._cache_size() == before
    # nested Python lists are pytrees of floats, not matrices: refused before tracing
    # with the callable named (they are not converted to arrays)
    with pytest.raises(ValueError, match="running_cost"):
        so.solve(prob.replace(params=dict(p2, R=np.asarray(p["R"]).tolist())),
                 options=ONE_STEP)
    # Python float scalars, NumPy scalars and 0-d JAX arrays share one compiled step
    from test_temporal import one_phase
    base = one_phase(N=10)
    sizes = []
    for Q in (1e6, np.float64(2e6), jnp.asarray(3e6), 4e6):
        assert np.isfinite(so.solve(base.replace(params=dict(base.params, Q=Q)),
                                    options=ONE_STEP).cost)
        sizes.append(solver.jit_chunk._cache_size())
    assert sizes[1:] == sizes[:1] * 3, sizes
    # an integer override of a float parameter is that float (it compiled again: 18 s for a
    # new user's hip mass, session 35); a float for an integer parameter is refused
    for Q in (5, np.int64(6)):
        assert np.isfinite(so.solve(base, params=dict(base.params, Q=Q), options=ONE_STEP).cost)
    assert solver.jit_chunk._cache_size() == sizes[0]
    counted = base.replace(params=dict(base.params, n=3))
    with pytest.raises(ValueError, match=r"params\['n'\]: expected an integer"):
        counted.data(params=dict(counted.params, n=3.5))
    # an integral float (a loaded solution's parameters are floats) is that integer
    assert counted.data(params=dict(counted.params, n=4.0)).params["n"].dtype.kind == "i"
    # a Status prints as its name, with a width too; numeric specs give the integer
    s = so.Status.NON_FINITE
    assert (str(s), f"{s:>11}", f"{s:d}", f"{s:03}") == ("NON_FINITE", " NON_FINITE", "3", "003")


def test_normalized_numbers_are_strong_float64_and_kept_where_they_already_are():
    """normalize_params and traced_options, the per-solve conversions of an MPC re-plan:
    every floating leaf comes out a strongly typed float64 array (a weakly typed JAX
    scalar, a float32 array, a Python or NumPy float), one that already is one is the same
    object, integers and booleans stay as they are; equal options give the same arrays,
    options that differ only in a number's type do not, and an array field still works."""
    from stiffopt.hybrid import normalize_params
    from stiffopt.solver import traced_options
    strong = jnp.asarray(np.arange(3.0))
    p = {"strong": strong, "weak": jnp.asarray(2.0), "f32": jnp.ones(2, jnp.float32),
         "py": 3.0, "np": np.float64(4.0), "int": 3, "bool": True, "ints": np.arange(2)}
    q = normalize_params(p)
    assert q["strong"] is strong
    for k in ("weak", "f32", "py", "np"):
        assert q[k].dtype == jnp.float64 and not q[k].weak_type, k
        np.testing.assert_array_equal(np.asarray(q[k]), np.asarray(p[k], dtype=float))
    assert q["int"] == 3 and q["bool"] is True and q["ints"].dtype == np.arange(2).dtype
    a, b = traced_options(so.ILQROptions(max_iter=7)), traced_options(so.ILQROptions(max_iter=7))
    assert all(x is y for x, y in zip(a, b)) and int(a.max_iter) == 7
    c = traced_options(so.ILQROptions(max_iter=7, tol=1))        # an int tolerance
    assert c.tol.dtype != a.tol.dtype and float(c.tol) == 1.0
    d = traced_options(so.ILQROptions(tol=jnp.asarray(1e-3)))     # unhashable: converted
    assert float(d.tol) == 1e-3 and d.tol.dtype == jnp.float64


def test_regularized_final_gains_shrink_the_law_and_leave_the_solution():
    """``gains_mu``: the final feedback gains at that regularization (units of Q_uu's
    curvature) are smaller at every node than the unregularized ones and vanish as it
    grows; the controls, states and cost of the solve do not change."""
    rng = np.random.default_rng(4)
    n, m, N, T = 3, 2, 12, 1.2
    p = random_params(rng, n, m)
    prob = so.HybridProblem([so.Phase(f0, h, N, T)], [], phi, n, m, x0=rng.normal(size=n),
                            params={k: jnp.asarray(v) for k, v in p.items()})
    base = so.solve(prob, np.zeros((N, m)))
    norms = []
    for g in (0.0, 0.1, 10.0, 1e8):
        sol = so.solve(prob, np.zeros((N, m)), options=so.ILQROptions(gains_mu=g))
        np.testing.assert_array_equal(sol.u[0], base.u[0])
        assert sol.cost == base.cost
        norms.append(np.linalg.norm(np.asarray(sol.gains[0]), axis=(1, 2)))
    np.testing.assert_array_equal(norms[0], np.linalg.norm(np.asarray(base.gains[0]), axis=(1, 2)))
    assert np.all(norms[0] > 0)
    for a, b in zip(norms, norms[1:]):
        assert np.all(b < a), (a, b)
    assert np.all(norms[-1] < 1e-5 * norms[0])
    with pytest.raises(ValueError, match="gains_mu"):
        so.solve(prob, np.zeros((N, m)), options=so.ILQROptions(gains_mu=-1.0))
