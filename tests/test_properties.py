"""Property-based checks (hypothesis) on random hybrid problems of fixed sizes (one compile)."""
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

import stiffopt as so
from lq import dense_quadratic, random_params, switched_problem

SETTINGS = settings(max_examples=12, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(seed=st.integers(0, 10 ** 6), bound=st.floats(0.2, 2.0))
def test_random_bounded_switched_lq_matches_dense_qp(seed, bound):
    rng = np.random.default_rng(seed)
    p = random_params(rng, 3, 2)
    x0 = 2 * rng.normal(size=3)
    lo, hi = -bound * np.ones(2), bound * np.ones(2)
    prob = switched_problem(p, x0, u_min=lo, u_max=hi)
    H, g, _, _ = dense_quadratic(switched_problem(p, x0))
    L = np.linalg.cholesky(H)
    n = sum(prob.num_steps)
    ref = lsq_linear(L.T, -np.linalg.solve(L, g), bounds=(np.tile(lo, n), np.tile(hi, n)),
                     method="bvls", tol=1e-14)
    sol = so.solve(prob, rng.normal(size=(n, 2)), options=so.ILQROptions(tol=1e-13, max_iter=200))
    U = np.concatenate(sol.u).ravel()
    assert np.all(U >= np.tile(lo, n)) and np.all(U <= np.tile(hi, n))
    J = lambda u: 0.5 * u @ H @ u + g @ u  # noqa: E731
    assert J(U) <= J(ref.x) + 1e-7 * (1 + abs(J(ref.x)))
    np.testing.assert_allclose(U, ref.x, atol=1e-5)


def pend(x, u, p):
    return jnp.array([x[1], -p["a"] * jnp.sin(x[0]) - p["c"] * x[1] ** 3 + u[0]])


def pend_cost(x, u, p):
    return p["r"] * u @ u + x @ x


def pend_final(x, p):
    return p["q"] * ((x[0] - jnp.pi) ** 2 + x[1] ** 2)


def kick(x, p):
    return jnp.array([x[0], -p["e"] * x[1] + jnp.sin(x[0])])


@SETTINGS
@given(seed=st.integers(0, 10 ** 6))
def test_random_nonlinear_hybrid_problems_end_cleanly(seed):
    prob, u0 = _pendulum_problem(seed)
    sol = so.solve(prob, u0, options=so.ILQROptions(max_iter=60))
    assert sol.status in (so.Status.CONVERGED, so.Status.MAX_ITERATIONS,
                          so.Status.LINE_SEARCH_FAILED)
    assert np.isfinite(sol.cost)
    # (can fail only once non-finite values are no longer repaired silently: issue 14 item 1)
    assert all(np.all(np.isfinite(a)) for a in sol.x + sol.u + sol.gains)
    assert sol.cost <= sol.history[0]["cost"] + 1e-12  # never worse than the initial guess
    # the reported cost is the cost of the returned controls (a fresh rollout of them)
    back = so.solve(prob, np.concatenate(sol.u), options=so.ILQROptions(max_iter=1))
    assert back.history[0]["cost"] == pytest.approx(sol.cost, rel=1e-9, abs=1e-12)


def _pendulum_problem(seed):
    rng = np.random.default_rng(seed)
    params = {"a": rng.uniform(1, 20), "c": rng.uniform(0, 2), "r": 10 ** rng.uniform(-4, 0),
              "q": 10 ** rng.uniform(0, 4), "e": rng.uniform(0.1, 1.0)}
    prob = so.HybridProblem([so.Phase(pend, pend_cost, 30, 1.0), so.Phase(pend, pend_cost, 20, 0.8)],
                            [so.Transition(kick, None)], pend_final, 2, 1,
                            x0=rng.normal(size=2), params=params, u_min=-5.0, u_max=5.0)
    return prob, rng.normal(size=(50, 1)) * 3


def test_free_controls_of_a_converged_solve_have_a_feedback_law():
    """L_k = -Quu^-1 Qux on the free controls; with a terminal cost on the state it is not
    zero (Vxx > 0 and du moves the state). Seed 1 of the property test above. (It was a
    strict xfail until the scale-free regularization: that solve now converges in 26
    iterations to a point with one free control per phase, both with gains; the old
    schedule, ``ILQROptions(mu_relative=False, mu_init=0, mu_min=1e-6, reg_alpha=0)``, ends
    at the 60-iteration cap with zero gains at 5 near-bound free controls of phase 0.)"""
    prob, u0 = _pendulum_problem(1)
    sol = so.solve(prob, u0, options=so.ILQROptions(max_iter=60))
    assert sol.status == so.Status.CONVERGED
    for j, (u, L) in enumerate(zip(sol.u, sol.gains)):
        free = np.abs(u[:, 0]) < 5.0 - 1e-3
        assert np.all(np.abs(L[free]).sum(axis=(1, 2)) > 0), (j, np.nonzero(free)[0])


def test_results_are_deterministic():
    rng = np.random.default_rng(3)
    prob = switched_problem(random_params(rng, 3, 2), rng.normal(size=3), u_min=-0.5, u_max=0.5)
    a = so.solve(prob, options=so.ILQROptions(max_iter=20))
    b = so.solve(prob, options=so.ILQROptions(max_iter=20))
    assert a.cost == b.cost
    for x, y in zip(a.u + a.x + a.gains, b.u + b.x + b.gains):
        np.testing.assert_array_equal(x, y)
