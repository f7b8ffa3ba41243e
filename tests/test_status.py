"""Failures are statuses, never silent repairs (issue 14 items 1-3): a non-finite gain or
state in a finished solve, gains from a Q_uu replaced by the identity, and an outer loop
whose kept inner solve was a loose one."""
import jax.numpy as jnp
import numpy as np

import stiffopt as so
from stiffopt import ilqr
from stiffopt.solver import make_solution, traced_options
from stiffopt.temporal import loop
from stiffopt.temporal.options import resolve


def _lin(x, u, p):
    return jnp.array([x[1], u[0]])


def _concave(x, u, p):
    """Running cost concave in u: Q_uu ~ -2e29 < 0, beyond any mu the schedule reaches."""
    return x @ x - 1e30 * u @ u


def _end(x, p):
    return (x[0] - 1.0) ** 2


def _problem(h=_concave, N=10):
    return so.HybridProblem([so.Phase(_lin, h, N, 1.0)], [], _end, 2, 1, x0=np.zeros(2),
                            u_min=-1.0, u_max=1.0)


def test_a_non_finite_gain_is_a_status_naming_phase_and_node_not_a_zero():
    prob = _problem(lambda x, u, p: x @ x + u @ u)
    data = prob.data()
    opts = so.ILQROptions()
    st = ilqr.jit_init(prob, data, (jnp.zeros((10, 1)),), traced_options(opts))
    L = st.L[0].at[3, 0, 1].set(jnp.nan)
    sol = make_solution(prob, data, st._replace(L=(L,)), opts, so.Status.CONVERGED, [])
    assert sol.status == so.Status.NON_FINITE
    assert "feedback gain of phase 0, node 3" in sol.message
    assert np.isnan(sol.gains[0][3, 0, 1])           # shown as it is, not zeroed
    # a non-finite state likewise, named where it first appears
    xs = st.xs[0].at[7, 0].set(jnp.inf)
    sol = make_solution(prob, data, st._replace(xs=(xs,)), opts, so.Status.CONVERGED, [])
    assert sol.status == so.Status.NON_FINITE and "state of phase 0, node 7" in sol.message
    # a finite solve keeps its status and message
    sol = make_solution(prob, data, st, opts, so.Status.CONVERGED, [])
    assert sol.status == so.Status.CONVERGED and sol.message == so.ilqr.MESSAGES[sol.status]


def test_final_gains_from_an_identity_hessian_are_flagged():
    """(Absolute mu: a ceiling in units of Q_uu's curvature, the default, is never reached
    by a uniformly concave Q_uu.)"""
    prob = _problem()
    data = prob.data()
    opts = traced_options(so.ILQROptions(mu_relative=False))
    st = ilqr.jit_init(prob, data, (jnp.full((10, 1), 0.5),), opts)
    # the gains-only step of a finished solve (solver.finish)
    done = st._replace(status=jnp.asarray(int(so.Status.CONVERGED), jnp.int32))
    assert int(ilqr.jit_step(prob, data, done, opts).status) == int(so.Status.INDEFINITE_GAINS)
    # and the gains-only pass of ilqr_loop (max_iter = 0, the temporal loop's route)
    gains_only = opts._replace(max_iter=jnp.zeros_like(opts.max_iter))
    start = ilqr.init_from_rollout(prob, st.xs, st.us, st.cost, gains_only)
    out = ilqr.ilqr_loop(prob, data, start, gains_only)
    assert int(out.status) == int(so.Status.INDEFINITE_GAINS)
    # the reason the loop stopped is kept beside the flag, in info and the message
    sol = make_solution(prob, prob.data(), st, so.ILQROptions(), so.Status.INDEFINITE_GAINS, [],
                        info={"stopped_as": "MAX_ITERATIONS"})
    assert sol.status == so.Status.INDEFINITE_GAINS
    assert "the iteration itself ended MAX_ITERATIONS" in sol.message
    # a convex problem's gains are not flagged
    convex = _problem(lambda x, u, p: x @ x + u @ u)
    st = ilqr.jit_init(convex, convex.data(), (jnp.full((10, 1), 0.5),), opts)
    done = st._replace(status=jnp.asarray(int(so.Status.CONVERGED), jnp.int32))
    assert int(ilqr.jit_step(convex, convex.data(), done, opts).status) == \
        int(so.Status.CONVERGED)


def _pendulum(x, u, p):
    return jnp.array([x[1], -9.81 * jnp.sin(x[0]) + u[0]])


def _swing_up():
    """A nonlinear swing-up (iLQR needs several iterations, so a loose solve stops early)."""
    return so.HybridProblem([so.Phase(_pendulum, lambda x, u, p: 1e-2 * u @ u, 30, 2.0)], [],
                            lambda x, p: 100.0 * ((x[0] - jnp.pi) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2), u_min=-5.0, u_max=5.0, integrator="rk4",
                            duration_cost=lambda d, p: jnp.sum(d))


def test_final_solution_comes_from_an_inner_solve_at_full_tolerance():
    prob = _swing_up()
    data = prob.data()
    t, variables, rule, settings = resolve(prob, so.TemporalOptions(), data)
    opts = traced_options(so.ILQROptions(tol=1e-10))
    v = loop.jit_pack(variables, data)
    us = (jnp.zeros((30, 1)),)
    loose = opts._replace(early_tol=jnp.asarray(1e-2), early_below=jnp.asarray(jnp.inf),
                          final_gains=jnp.asarray(False))
    inner = loop.inner_solve(prob, variables, v, data, us, loose, *loop.zero_policy(prob, us))
    assert int(inner.status) == int(so.Status.CONVERGED)
    assert not bool(ilqr.converged_to(inner, opts.tol))     # it stopped at the loose tol
    state = loop.start(prob, variables, rule, data, v, inner, opts, settings)
    final, extra, stopped = loop.final_solve(prob, variables, data, state, opts)
    assert extra > 0 and bool(ilqr.converged_to(final, opts.tol)) and not stopped
    # a time limit polled in that re-solve: stopped before its first chunk, the kept solve
    # with its gains; never stopped, the same re-solve
    cut, extra, stopped = loop.final_solve(prob, variables, data, state, opts,
                                           should_stop=lambda: True)
    assert stopped and extra == 0 and float(cut.cost) == float(inner.cost)
    assert all(np.isfinite(np.asarray(g)).all() for g in cut.L)
    same, extra2, stopped = loop.final_solve(prob, variables, data, state, opts,
                                             should_stop=lambda: False)
    assert not stopped and float(same.cost) == float(final.cost)
    assert float(final.cost) < float(inner.cost)
    # a kept solve at full tolerance gets its gains only
    full = loop.inner_solve(prob, variables, v, data, us, opts._replace(
        final_gains=jnp.asarray(False)), *loop.zero_policy(prob, us))
    state = loop.start(prob, variables, rule, data, v, full, opts, settings)
    final, extra, stopped = loop.final_solve(prob, variables, data, state, opts)
    assert extra == 0 and float(final.cost) == float(full.cost) and not stopped
