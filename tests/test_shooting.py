"""Infeasible starts (multiple shooting, FDDP; stiffopt.shooting): an LQ problem from an
infeasible state guess reaches the feasible solve's optimum in one step with every gap
closed exactly; box limits, a reset and a via point keep working; a solve that stops with
gaps open is INFEASIBLE, never CONVERGED; bad guesses are refused; numbers never recompile."""
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt import ilqr, shooting, solver

import lq
from test_temporal import T_star, one_phase


def _lq(bounds=None, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = (None, None) if bounds is None else bounds
    return lq.switched_problem(lq.random_params(rng, 3, 2), rng.normal(size=3), N=(8, 6),
                               u_min=lo, u_max=hi)


def _guess(prob, seed=1):
    """Random nodes: gaps at the initial state, inside both phases and at the reset."""
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(N + 1, prob.state_dim)) for N in prob.num_steps]


def _close(a, b, tol):
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=tol, atol=tol)


def test_lq_from_an_infeasible_start_converges_in_one_step():
    prob = _lq()
    ref = so.solve(prob)
    assert ref.converged
    x_init = _guess(prob)
    # the undamped Newton step (mu_init = 0; the default starts regularized, relative to
    # Q_uu's curvature, and then needs a few more steps even on an LQ problem)
    one = so.solve(prob, x_init=x_init, options=so.ILQROptions(max_iter=1, mu_init=0.0))
    assert one.iterations == 1 and one.history[0]["max_gap"] > 0.1
    assert one.info["max_gap"] == 0.0                  # closed exactly by the full step
    assert one.status == so.Status.MAX_ITERATIONS      # (not INFEASIBLE: no gap is open)
    assert one.cost == pytest.approx(ref.cost, rel=1e-10)
    _close(one.u, ref.u, 1e-8)
    _close(one.x, ref.x, 1e-8)
    # the states are a rollout of the controls again
    _close(one.x, so.rollout(prob, prob.data(), tuple(jnp.asarray(u) for u in one.u)), 1e-12)
    full = so.solve(prob, x_init=x_init)
    assert full.status == so.Status.CONVERGED and full.info["max_gap"] == 0.0
    assert full.cost == pytest.approx(ref.cost, rel=1e-12)


def test_box_limits_reset_and_via_point_from_a_straight_line():
    """A hybrid problem with a jump, a via point and active control limits, started on the
    straight line to a goal state (gaps at the reset too), ends at the feasible start's
    optimum."""
    prob = _lq(bounds=(-0.4, 0.5))
    ref = so.solve(prob)
    assert ref.converged
    assert any(np.any(np.isclose(u, b)) for u in ref.u for b in (-0.4, 0.5))   # limits act
    x_line = so.straight_line_guess(prob, np.array([1.0, -1.0, 0.5]))
    assert [a.shape for a in x_line] == [(9, 3), (7, 3)]
    np.testing.assert_allclose(x_line[0][0], prob.x0)
    np.testing.assert_allclose(x_line[1][-1], [1.0, -1.0, 0.5])
    sol = so.solve(prob, x_init=x_line)
    assert sol.status == so.Status.CONVERGED and sol.info["max_gap"] == 0.0
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9)
    _close(sol.u, ref.u, 1e-6)
    assert all(np.all((u >= -0.4 - 1e-12) & (u <= 0.5 + 1e-12)) for u in sol.u)


def _ball(x, u, p):
    """A point mass with thrust and quadratic drag (nonlinear)."""
    sp = jnp.sqrt(x[2] ** 2 + x[3] ** 2 + 1e-4)
    return jnp.array([x[2], x[3], u[0] - p["drag"] * sp * x[2],
                      u[1] - p["drag"] * sp * x[3] - 9.81])


def _effort(x, u, p):
    return 0.5 * u @ u


def _bounce(x, p):
    return jnp.array([x[0], x[1], x[2], -0.8 * x[3]])


def _floor(x, p):
    return 100.0 * ((x[0] - 1.0) ** 2 + x[1] ** 2)


def _catch(x, p):
    return 100.0 * jnp.sum((x - p["goal"]) ** 2)


def test_nonlinear_bounce_from_a_straight_line_matches_the_feasible_start():
    """Nonlinear (drag) two-phase problem with an impact reset, a via point on the floor and
    active thrust limits: the straight-line start closes its gaps (the reset's included)
    and ends at the optimum of the zero-control start."""
    goal = np.array([2.0, 0.5, 1.0, 0.0])
    phases = [so.Phase(_ball, _effort, 12, 0.5), so.Phase(_ball, _effort, 12, 0.5)]
    prob = so.HybridProblem(phases, [so.Transition(_bounce, _floor)], _catch, 4, 2,
                            x0=np.array([0.0, 1.0, 1.0, 0.0]),
                            params={"drag": 0.3, "goal": jnp.asarray(goal)}, u_min=-4.0,
                            u_max=4.0)
    ref = so.solve(prob)
    sol = so.solve(prob, x_init=so.straight_line_guess(prob, goal))
    assert ref.converged and sol.status == so.Status.CONVERGED
    assert sol.history[0]["max_gap"] > 0.1 and sol.info["max_gap"] == 0.0
    assert sum(np.sum(np.isclose(np.abs(u), 4.0)) for u in sol.u) > 10     # limits act
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9)
    _close(sol.u, ref.u, 1e-5)


def test_open_gaps_are_infeasible_never_converged():
    """Stopped before its gaps are closed, a solve is INFEASIBLE with the largest gap named;
    the iteration itself never declares convergence while gaps are open."""
    prob = _lq()
    data = prob.data()
    opts = so.solver.traced_options(so.ILQROptions(tol=1e30))   # any step "stationary"
    xs = tuple(jnp.asarray(a) for a in _guess(prob))
    us = tuple(jnp.zeros((N, 2)) for N in prob.num_steps)
    st = shooting.jit_init_guess(prob, data, us, xs, opts)
    step = ilqr.jit_step(prob, data, st, opts)
    assert int(step.status) != int(so.Status.CONVERGED)        # gaps were open before it
    assert float(so.phases.max_gap(step.gaps)) == 0.0
    assert int(ilqr.jit_step(prob, data, step, opts).status) == int(so.Status.CONVERGED)
    sol = so.solver.make_solution(prob, data, st, so.ILQROptions(), so.Status.MAX_ITERATIONS,
                                  [])
    assert sol.status == so.Status.INFEASIBLE and not sol.converged
    assert "gaps" in sol.message and "MAX_ITERATIONS" in sol.message
    assert sol.info["max_gap"] == pytest.approx(float(so.phases.max_gap(st.gaps)))


def test_bad_state_guesses_are_refused():
    prob = _lq()
    good = _guess(prob)
    with pytest.raises(ValueError, match=r"x_init: expected one \(N_j\+1, 3\) array per phase"):
        so.solve(prob, x_init=good[:1])
    with pytest.raises(ValueError, match=r"x_init\[1\]: expected shape \(7, 3\), received \(6, 3\)"):
        so.solve(prob, x_init=[good[0], good[1][:-1]])
    bad = [good[0].copy(), good[1]]
    bad[0][2, 1] = np.nan
    with pytest.raises(ValueError, match=r"x_init\[0\]: expected finite values"):
        so.solve(prob, x_init=bad)
    with pytest.raises(ValueError, match="x_init"):
        so.solve(prob, x_init=np.zeros((9, 3)))
    with pytest.raises(ValueError, match=r"x_goal: expected finite values of shape \(3,\)"):
        so.straight_line_guess(prob, np.zeros(2))


def test_new_state_guesses_do_not_recompile():
    prob = _lq()
    so.solve(prob, x_init=_guess(prob, 2), options=so.ILQROptions(max_iter=2))
    sizes = (solver.jit_chunk._cache_size(), shooting.jit_init_guess._cache_size())
    for seed in (3, 4):
        so.solve(prob.replace(x0=np.ones(3) * seed), x_init=_guess(prob, seed),
                 options=so.ILQROptions(max_iter=2, tol=1e-6 * seed))
    assert (solver.jit_chunk._cache_size(), shooting.jit_init_guess._cache_size()) == sizes


def test_free_timing_from_a_state_guess_reaches_the_analytic_duration():
    """Algorithm 1 from a straight-line guess: the fixed-time solve closes the gaps, then
    the outer loop finds the analytic T* of the rest-to-rest double integrator."""
    prob = one_phase(N=40)
    sol = so.solve_spatiotemporal(prob, x_init=so.straight_line_guess(prob, [1.0, 0.0]),
                                  temporal=so.TemporalOptions(tol=1e-7))
    assert sol.converged, sol.message
    assert sol.info["feasibility_solve"]["max_gap"] == 0.0
    assert sol.final_time == pytest.approx(T_star(1.0, 1.0), rel=5e-3)
    ref = so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(tol=1e-7))
    assert sol.final_time == pytest.approx(ref.final_time, rel=1e-5)
    assert sol.cost == pytest.approx(ref.cost, rel=1e-8)
