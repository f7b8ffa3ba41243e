"""Temporal optimization (eqs. 28-32): exact gradients and analytic optimal durations."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt.temporal import (TemporalOptions, OuterVariables, outer_gradient,
                               solve_spatiotemporal)


def di(x, u, p):
    return jnp.array([x[1], u[0]])


def effort(x, u, p):
    return u @ u


def rest_at(x, p):
    return p["Q"] * ((x[0] - p["D"][-1]) ** 2 + x[1] ** 2)


def via_rest(x, p):
    return p["Q"] * ((x[0] - p["D"][0]) ** 2 + x[1] ** 2)


def stop(x, p):
    return jnp.array([x[0], 0.0])


def time_cost(d, p):
    return p["w"] * jnp.sum(d)


def one_phase(N=200, T=2.0, integrator="rk4"):
    return so.HybridProblem([so.Phase(di, effort, N, T)], [], rest_at, 2, 1, x0=np.zeros(2),
                            params={"Q": 1e6, "D": jnp.array([1.0]), "w": 1.0},
                            duration_cost=time_cost, integrator=integrator)


def two_phase(N=(150, 150)):
    return so.HybridProblem(
        [so.Phase(di, effort, N[0], 2.0), so.Phase(di, effort, N[1], 1.0)],
        [so.Transition(stop, via_rest)], rest_at, 2, 1, x0=np.zeros(2),
        params={"Q": 1e6, "D": jnp.array([1.0, 1.5]), "w": 1.0}, duration_cost=time_cost,
        integrator="rk4")


def T_star(D, w):
    """Rest-to-rest double integrator, J = 12 D^2/T^3 + w T  =>  T* = (36 D^2 / w)^(1/4)."""
    return (36.0 * D ** 2 / w) ** 0.25


@pytest.mark.parametrize("method", ["quasi-newton", "gradient"])
def test_single_phase_reaches_analytic_optimal_duration(method):
    prob = one_phase()
    t = TemporalOptions(method=method, tol=1e-7, learning_rate=0.05, max_outer=300)
    sol = solve_spatiotemporal(prob, temporal=t)
    assert sol.final_time == pytest.approx(T_star(1.0, 1.0), rel=5e-3)
    assert sol.cost == pytest.approx(12 / T_star(1, 1) ** 3 + T_star(1, 1), rel=1e-3)
    assert sol.beta[0] == pytest.approx(2.0 / sol.final_time, rel=1e-12)  # eq. 29


def test_two_phase_reaches_known_switching_instant():
    prob = two_phase()
    sol = solve_spatiotemporal(prob, temporal=TemporalOptions(tol=1e-7))
    T1, T2 = T_star(1.0, 1.0), T_star(0.5, 1.0)
    assert sol.switching_times[0] == pytest.approx(T1, rel=5e-3)   # eq. 31
    assert sol.final_time == pytest.approx(T1 + T2, rel=5e-3)      # eq. 32
    # holding phase 0 fixed optimizes phase 1 alone
    held = solve_spatiotemporal(prob, temporal=TemporalOptions(tol=1e-7, free=[False, True]))
    assert held.durations[0] == 2.0
    assert held.durations[1] == pytest.approx(T2, rel=5e-3)


def test_duration_gradient_matches_central_differences():
    prob = two_phase(N=(40, 30))
    data = prob.data()
    us = (jnp.asarray(np.random.default_rng(0).normal(size=(40, 1))),
          jnp.asarray(np.random.default_rng(1).normal(size=(30, 1))))
    layout = OuterVariables((0, 1), ())
    v = jnp.log(data.durations)
    g = np.asarray(outer_gradient(prob, layout, v, data, us))

    def J(d):
        return float(so.total_cost(prob, data._replace(durations=jnp.asarray(d)), us))
    d0 = np.asarray(data.durations)
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1e-6
        fd = (J(d0 + e) - J(d0 - e)) / 2e-6
        # the gradient is taken in log-duration: dJ/dlog(tau) = tau dJ/dtau
        assert g[i] == pytest.approx(fd * d0[i], rel=1e-6)
    # and in beta (eq. 30): dJ/dbeta = -tau_nom / beta^2 * dJ/dtau, at beta = 1
    gb = jax.grad(lambda b: so.total_cost(prob, data._replace(durations=data.durations / b), us))(
        jnp.ones(2))
    np.testing.assert_allclose(np.asarray(gb), -g, rtol=1e-10)


def test_discrete_jacobians_match_central_differences():
    from stiffopt.experiments import brachiation as bx
    from stiffopt.hybrid import discrete_step
    from stiffopt.ilqr import linearize
    prob = bx.swing_problem(N=3)
    p = prob.params
    F = jax.jit(lambda x, u: discrete_step(prob.phases[0].dynamics, "rk4")(x, u, 0.01, p))
    rng = np.random.default_rng(0)
    x = prob.x0 + 0.1 * rng.normal(size=8)
    u = np.array([0.3, 0.5])
    xs = (jnp.stack([x] * 4),)
    us = (jnp.stack([u] * 3),)
    A, B, _ = linearize(prob, prob.data(durations=[0.03]), xs, us)
    eps = 1e-6
    fdA = np.stack([(F(x + eps * e, u) - F(x - eps * e, u)) / (2 * eps) for e in np.eye(8)], 1)
    fdB = np.stack([(F(x, u + eps * e) - F(x, u - eps * e)) / (2 * eps) for e in np.eye(2)], 1)
    np.testing.assert_allclose(A[0][0], fdA, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(B[0][0], fdB, rtol=1e-6, atol=1e-8)


def test_reset_jacobian_matches_central_differences():
    from stiffopt.ilqr import linearize

    def bounce(x, p):  # a nonlinear reset
        return jnp.array([jnp.sin(x[0]), -p["e"] * x[1] * jnp.cos(x[0])])
    prob = so.HybridProblem([so.Phase(di, effort, 2, 1.0), so.Phase(di, effort, 2, 1.0)],
                            [so.Transition(bounce, None)], rest_at, 2, 1, x0=np.zeros(2),
                            params={"Q": 1.0, "D": jnp.array([1.0]), "e": 0.7})
    x = np.array([0.4, -1.3])
    xs = (jnp.stack([x] * 3), jnp.stack([x] * 3))
    us = (jnp.zeros((2, 1)), jnp.zeros((2, 1)))
    _, _, G = linearize(prob, prob.data(), xs, us)
    eps = 1e-6
    fd = np.stack([(np.asarray(bounce(x + eps * e, prob.params)) -
                    np.asarray(bounce(x - eps * e, prob.params))) / (2 * eps)
                   for e in np.eye(2)], 1)
    np.testing.assert_allclose(G[0], fd, rtol=1e-7, atol=1e-9)


def test_temporal_options_are_validated():
    prob = one_phase(N=10)
    for t, match in [(TemporalOptions(method="newton"), "method"),
                     (TemporalOptions(free=[True, False]), "free"),
                     (TemporalOptions(duration_bounds=(-1.0, 3.0)), "duration_bounds"),
                     (TemporalOptions(duration_bounds=(0.1, float("nan"))), "duration_bounds"),
                     (TemporalOptions(free=("no",)), "free"),
                     (TemporalOptions(duration_bounds=(3.0, 4.0)), "durations"),
                     (TemporalOptions(free_params=("nope",)), "free_params"),
                     (TemporalOptions(tol=-1.0), "tol"),
                     (TemporalOptions(inexact_tol=float("nan")), "inexact_tol")]:
        with pytest.raises(ValueError, match=match):
            solve_spatiotemporal(prob, temporal=t)


def test_temporal_solve_compiles_once_and_never_again_for_new_numbers():
    from stiffopt import temporal
    prob = one_phase(N=30)  # a structure no other test compiles
    jits = (temporal.inner.inner_solve, temporal.loop.accept,
            temporal.sensitivities.jit_outer_derivatives)
    before = [f._cache_size() for f in jits]
    solve_spatiotemporal(prob, temporal=TemporalOptions(tol=1e-7))
    n = [f._cache_size() for f in jits]
    # several outer steps; the inner solve compiled once for the first solve, all steps and
    # the final gains, the outer derivatives once for the first (Hessian) and later steps
    assert n == [b + 1 for b in before]
    p2 = dict(prob.params, w=2.0, D=jnp.array([1.3]))
    sol = solve_spatiotemporal(prob.replace(params=p2, x0=np.array([0.1, 0.0])), durations=[1.5],
                               temporal=TemporalOptions(tol=1e-6, trust_radius=0.2))
    assert [f._cache_size() for f in jits] == n
    assert sol.final_time == pytest.approx((36 * 1.2 ** 2 / 2.0) ** 0.25, rel=5e-3)
