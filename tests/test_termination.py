"""Termination of iLQR (issue 15 item 1): stationarity (``CONVERGED``), stagnation
(``STALLED``), both scale-free."""
import jax.numpy as jnp
import numpy as np

import stiffopt as so
from stiffopt import ilqr, solver
from stiffopt.hybrid import batch_data
from lq import random_params, switched_problem

COST_KEYS = ("Q", "R", "q", "Qf", "Qv")


def _lq(scale=1.0, seed=3):
    rng = np.random.default_rng(seed)
    p = random_params(rng, 3, 2)
    p = {k: (v * scale if k in COST_KEYS else v) for k, v in p.items()}
    return switched_problem(p, rng.normal(size=3))


def test_lq_converges_after_one_step_and_the_stationarity_test():
    """An LQ problem (two phases, a jump and a via point): the first step reaches the
    optimum, the second iteration finds its expected reduction zero and stops. (Unregularized
    start: the default ``mu_init`` damps the first steps, which then take 4 iterations.)"""
    sol = so.solve(_lq(), np.ones(2) * 3.0, options=so.ILQROptions(mu_init=0.0))
    assert sol.status == so.Status.CONVERGED
    assert sol.iterations == 2
    assert sol.history[1]["alpha"] == 1.0
    assert sol.history[2]["expected"] <= 1e-8 * abs(sol.cost)


def test_scaled_costs_stop_after_the_same_iterations():
    """Multiplying every cost term by 1e5 or 1e-2 changes neither the iterates nor the
    iteration at which the test fires (no absolute threshold in the default options)."""
    base = so.solve(_lq(), np.ones(2) * 3.0)
    for s in (1e5, 1e-2):
        sol = so.solve(_lq(s), np.ones(2) * 3.0)
        assert sol.status == so.Status.CONVERGED
        assert sol.iterations == base.iterations
        np.testing.assert_allclose(sol.u[1], base.u[1], rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(sol.cost, s * base.cost, rtol=1e-9)


def test_stationarity_measure_is_independent_of_the_regularization():
    """Along k = -(h + mu)^-1 g the model's largest reduction is g^2 / (2 h) for every mu,
    whereas the full step's expected reduction -(dV1 + dV2) shrinks like 1/mu."""
    g, h = 0.7, 2.5
    for mu in (0.0, 1.0, 1e3, 1e8):
        k = -g / (h + mu)
        dV1, dV2 = k * g, 0.5 * h * k * k
        np.testing.assert_allclose(float(ilqr.stationarity(dV1, dV2)), g * g / (2 * h),
                                   rtol=1e-12)
    assert float(ilqr.stationarity(-1.0, -0.5)) == np.inf    # unbounded model: not stationary
    assert float(ilqr.stationarity(0.0, 0.0)) == 0.0


def _integrator(x, u, p):
    return u


def _effort(x, u, p):
    return p["r"] * u @ u


def _wrapped_terminal(x, p):
    """(a + 1)^2 with a = (x - pi) mod 2 pi: smallest at a = 0, the edge of the jump
    (x = -pi from above), where its slope is 2: no stationary point on this branch."""
    a = x[0] - jnp.pi
    a = a - 2 * jnp.pi * jnp.floor(a / (2 * jnp.pi))
    return p["w"] * (a + 1.0) ** 2


def _kink_problem(w=10.0):
    return so.HybridProblem([so.Phase(_integrator, _effort, 10, 1.0)], [], _wrapped_terminal,
                            1, 1, x0=np.array([0.2]), params={"r": 0.01, "w": w},
                            integrator="euler")


def test_a_minimum_at_a_jump_of_the_cost_stops_with_its_own_status_at_the_jump():
    """The full step keeps crossing the jump; accepted steps get ever shorter until no step
    is accepted: the solve ends COST_JUMP (not LINE_SEARCH_FAILED: its last line search saw
    an increase that did not shrink with the step), well before the cap, at the jump, at
    either scale of the cost."""
    opts = so.ILQROptions(max_iter=500)
    sols = [so.solve(_kink_problem(w), np.zeros(1), options=opts) for w in (10.0, 1e5)]
    for sol in sols:
        assert sol.status == so.Status.COST_JUMP, sol.status
        assert "jump of the cost" in sol.message
        assert sol.iterations < 200
        assert -np.pi - 1e-12 < sol.x[0][-1, 0] < -np.pi + 1e-2  # at the jump (to rounding)


def test_the_jump_test_tells_a_jump_from_smooth_and_kinked_costs():
    """cost_jump on trial costs along one direction, at steps a and 8a: a step of height 3.9
    is a jump at every a; a smooth cost along a descent direction (J0 - a + 50 a^2, rising
    for a > 0.02) and a kink (J0 + 2|a|) never are, nor is an increase at rounding level."""
    J0, scale = 10.0, 10.0
    for a in 0.5 ** np.arange(1, 20):
        a8 = 8 * a
        assert ilqr.cost_jump(J0, J0 + 3.9, J0 + 3.9, scale)
        assert not ilqr.cost_jump(J0, J0 - a + 50 * a * a, J0 - a8 + 50 * a8 * a8, scale)
        assert not ilqr.cost_jump(J0, J0 + 2 * a, J0 + 2 * a8, scale)
    assert not ilqr.cost_jump(J0, J0 + 1e-13, J0 + 1e-13, scale)     # rounding, not a jump
    assert not ilqr.cost_jump(J0, J0 + 3.9, np.inf, scale)             # non-finite trial


def test_termination_options_are_traced():
    prob = _lq()
    so.solve(prob, options=so.ILQROptions(max_iter=3))
    before = solver.jit_chunk._cache_size()
    so.solve(prob, options=so.ILQROptions(max_iter=3, stall_tol=1e-3, stall_iter=2, tol=1e-6,
                                          stall_stationary=1e-2))
    assert solver.jit_chunk._cache_size() == before


def _sine(x, u, p):
    return jnp.sin(x) + u


def _to_two(x, p):
    return p["w"] * (x[0] - 2.0) ** 2


def _sine_problem():
    return so.HybridProblem([so.Phase(_sine, _effort, 20, 2.0)], [], _to_two, 1, 1,
                            x0=np.array([0.1]), params={"r": 0.5, "w": 50.0})


def test_an_inner_solve_that_cannot_beat_its_reference_stops_early():
    """With early_tol set (the outer loop's inner solves), a solve whose cost stays above
    early_below stops ABOVE_REFERENCE once its own stationarity measure is small against
    the gap, in fewer iterations than the full solve and above the reference; a reachable
    reference changes nothing."""
    prob = _sine_problem()
    u0 = np.full(1, -1.0)
    full = so.solve(prob, u0)
    assert full.status == so.Status.CONVERGED and full.iterations > 3
    ref = 0.5 * full.cost
    cut = so.solve(prob, u0, options=so.ILQROptions(early_tol=1e-12, early_below=ref))
    assert cut.status == so.Status.ABOVE_REFERENCE
    assert cut.iterations < full.iterations and cut.cost > ref
    assert cut.history[-1]["expected"] <= ilqr.HOPELESS * (cut.cost - ref)
    easy = so.solve(prob, u0, options=so.ILQROptions(early_tol=1e-12,
                                                      early_below=2.0 * full.cost))
    assert easy.status == so.Status.CONVERGED


def test_a_smooth_stall_at_the_models_precision_is_converged_and_says_so():
    """A stall on a smooth problem where the unregularized Newton decrement (probed at
    mu = 0 one step before the stall test fires) is below stall_stationary |J| ends
    CONVERGED, its `expected` that decrement; with stall_stationary tiny the same stall
    is STALLED. (stall_tol 1e-6: the two last Newton steps lower J by less; tol 1e-30 keeps
    the stationarity test from firing first.)"""
    prob = _sine_problem()
    kw = dict(tol=1e-30, stall_tol=1e-6, stall_iter=2)
    sol = so.solve(prob, np.full(1, -1.0), options=so.ILQROptions(**kw))
    assert sol.status == so.Status.CONVERGED
    assert sol.iterations < 20
    newton = sol.history[-1]["expected"]
    assert 0 < newton <= 1e-4 * abs(sol.cost)
    assert sol.info["stop_test"] == "stall at model precision"      # which test ended it
    assert "model's precision" in sol.message and "tol test did not fire" in sol.message
    plain = so.solve(prob, np.full(1, -1.0))
    assert plain.converged and plain.info["stop_test"] == "stationarity"
    strict = so.solve(prob, np.full(1, -1.0), options=so.ILQROptions(stall_stationary=1e-30,
                                                                      **kw))
    assert strict.status == so.Status.STALLED
    assert strict.iterations == sol.iterations
    np.testing.assert_allclose(strict.cost, sol.cost, rtol=1e-12)


def test_final_gains_are_at_gains_mu_even_where_the_last_step_moved_nothing():
    """The LQ solve ends on a step that moved nothing (alpha 0: its expected reduction is
    zero). Its final gains still come from a pass at ``gains_mu`` (they were that step's
    own, whatever gains_mu said, before session 37): larger gains_mu, smaller gains, the
    batched solve's the same as the single one's."""
    prob = _lq()
    norms = []
    for gm in (0.0, 10.0, 1e8):
        opts = so.ILQROptions(mu_init=0.0, gains_mu=gm)
        sol = so.solve(prob, np.ones(2) * 3.0, options=opts)
        assert sol.status == so.Status.CONVERGED and sol.history[-1]["alpha"] == 0.0
        batch = so.solve_batch(prob, batch_data(prob.data(), 1),
                               [np.full((1, n, 2), 3.0) for n in prob.num_steps], options=opts)
        for j in range(len(prob.num_steps)):
            np.testing.assert_allclose(np.asarray(batch.L[j][0]), np.asarray(sol.gains[j]),
                                       rtol=1e-8, atol=1e-12)
        norms.append(np.linalg.norm(sol.gains[0]))
    assert norms[0] > norms[1] > norms[2] and norms[2] < 1e-4 * norms[0]
