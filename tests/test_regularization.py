"""The regularization of iLQR is scale-free (issue 15): ``mu`` is measured in units of the
curvature of :math:`Q_{uu}` along the step, so multiplying the cost by any constant leaves
the iterates unchanged; an absolute ``mu`` (``mu_relative=False``) does not."""
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt import ilqr, solver


def _pendulum(x, u, p):
    return jnp.array([x[1], -9.81 * jnp.sin(x[0]) - 0.1 * x[1] + u[0]])


def _effort(x, u, p):
    return p["c"] * 0.1 * u @ u


def _upright(x, p):
    return p["c"] * 100.0 * ((x[0] - jnp.pi) ** 2 + x[1] ** 2)


def _swing_up(N=30):
    """A torque-limited pendulum swing-up (|u| <= 3 against m g l = 9.81: it must pump), its
    every cost term multiplied by ``params["c"]`` (traced: one compiled solver)."""
    return so.HybridProblem([so.Phase(_pendulum, _effort, N, 3.0)], [], _upright, 2, 1,
                            x0=np.zeros(2), params={"c": 1.0}, u_min=np.array([-3.0]),
                            u_max=np.array([3.0]))


def _solve(prob, c, **kw):
    """With a damped start (``mu_init = 1e-2``: the default starts at 0, and this problem
    then never needs mu), so that the regularization's units matter from the first step."""
    kw = {"mu_init": 1e-2, **kw}
    return so.solve(prob, np.zeros(1), params={"c": c}, options=so.ILQROptions(**kw))


def test_scaled_costs_take_the_same_iterations_to_the_same_argmin():
    """A nonlinear solve whose regularization engages (line-search steps below 1, mu > 0):
    with the cost multiplied by 1e-2 and 1e4 it takes the same iterations, the same steps
    and reaches the same controls."""
    prob = _swing_up()
    base = _solve(prob, 1.0)
    assert base.status == so.Status.CONVERGED
    assert max(h["mu"] for h in base.history[1:]) > 0
    for c in (1e-2, 1e4):
        sol = _solve(prob, c)
        assert sol.status == base.status
        assert sol.iterations == base.iterations
        assert [h["alpha"] for h in sol.history[1:]] == [h["alpha"] for h in base.history[1:]]
        np.testing.assert_allclose(sol.u[0], base.u[0], rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(sol.cost, c * base.cost, rtol=1e-9)
        mus = np.array([h["mu"] for h in sol.history[1:]])
        np.testing.assert_allclose(mus, c * np.array([h["mu"] for h in base.history[1:]]),
                                   rtol=1e-6)


def test_an_absolute_mu_is_not_scale_free():
    """The same three solves with the absolute schedule (``mu_relative=False``, the same
    numbers as absolute mu): the iterations differ with the scale, which is what the
    relative rule removes."""
    prob = _swing_up()
    its = {_solve(prob, c, mu_relative=False).iterations for c in (1e-2, 1.0, 1e4)}
    assert len(its) > 1, its


def test_curvature_is_the_rayleigh_quotient_of_quu_along_the_step():
    """For one node, dV2 = l' Q l / 2: curvature = l' Q l / l' l, scaling with Q; 1 for a
    zero step."""
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 3))
    Q = M @ M.T + np.eye(3)
    l = rng.normal(size=(5, 3))
    dV2 = 0.5 * np.einsum("ki,ij,kj->", l, Q, l)
    expect = 2 * dV2 / np.sum(l * l)
    assert float(ilqr.curvature((jnp.asarray(l),), dV2)) == pytest.approx(expect, rel=1e-12)
    assert float(ilqr.curvature((jnp.asarray(l),), 1e4 * dV2)) == pytest.approx(1e4 * expect,
                                                                             rel=1e-12)
    assert float(ilqr.curvature((jnp.zeros((5, 3)),), 0.0)) == 1.0


def test_regularization_options_are_traced():
    prob = _swing_up(12)
    _solve(prob, 1.0, max_iter=3)
    before = solver.jit_chunk._cache_size()
    _solve(prob, 1.0, max_iter=3, mu_relative=False, mu_min=1e-2, mu_init=0.5, reg_alpha=0.1)
    assert solver.jit_chunk._cache_size() == before


def _scaled_integrator(c, N=20):
    """x' = u, J = c (int u^2 + 4 (x(T) - 1)^2 + 0.3 T), Euler: J*(T) = c (4 / (1 + 4 T) +
    0.3 T) exactly (tests/test_sensitivity.py), every term multiplied by ``c``."""
    return so.HybridProblem(
        [so.Phase(lambda x, u, p: u, lambda x, u, p: p["c"] * u @ u, N, 1.0)], [],
        lambda x, p: p["c"] * 4.0 * (x[0] - 1.0) ** 2, 1, 1, x0=np.zeros(1),
        params={"c": c}, duration_cost=lambda d, p: p["c"] * 0.3 * jnp.sum(d),
        integrator="euler")


def test_the_outer_hessian_floor_is_relative_like_the_inner_schedule():
    """The exact Hessian of J*(log T) that starts the outer quasi-Newton matrix is
    regularized with max(mu, mu_min * unit), the unit that of the inner schedule
    (riccati.curvature): multiplying the cost by c multiplies it by c, and at every scale it
    is the analytic d2J*/dv2 to the accuracy the floor allows. (With mu_min taken as an
    absolute number the cost scaled by 1e-4, Q_uu ~ 1e-5, was regularized by 1e-3.)"""
    from stiffopt.solver import initial_controls, traced_options
    from stiffopt.temporal import loop, options as temporal_options, sensitivities
    opts = traced_options(so.ILQROptions(tol=1e-14, max_iter=50))
    Hs = {}
    for c in (1e-4, 1.0, 1e4):
        prob = _scaled_integrator(c)
        data = prob.data()
        _, layout, _, _ = temporal_options.resolve(prob, so.TemporalOptions(), data)
        v = loop.jit_pack(layout, data)
        us = initial_controls(prob, None)
        st = loop.inner_solve(prob, layout, v, data, us, opts, *loop.zero_policy(prob, us))
        st = st._replace(mu=jnp.zeros_like(st.mu))      # the floor alone regularizes
        g, H, ok, _ = sensitivities.outer_derivatives(prob, layout, True, v, data, st, opts, True)
        assert bool(ok)
        Hs[c] = float(H[0, 0]) / c
    w, T = 4.0, 1.0
    exact = T ** 2 * 2 * w ** 3 / (1 + w * T) ** 3 + T * (-w ** 2 / (1 + w * T) ** 2 + 0.3)
    for c, h in Hs.items():
        assert h == pytest.approx(Hs[1.0], rel=1e-6), (c, h, Hs[1.0])
        assert h == pytest.approx(exact, rel=1e-5), (c, h, exact)
