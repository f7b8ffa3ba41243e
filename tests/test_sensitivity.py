"""Second-order sensitivity of the optimal cost to the timing (exact outer Newton matrix),
the inexact inner solves of the outer loop and the batched line search."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt import ilqr, temporal
from stiffopt.temporal import loop, options as temporal_options_module, sensitivities, variables
from stiffopt.solver import initial_controls, traced_options
from test_temporal import two_phase


def integrator_problem(w=4.0, c=0.3, T=1.0, N=50):
    """x' = u, J = int u^2 + w (x(T) - 1)^2 + c T. With Euler steps the discrete optimum is
    u = w / (1 + w T) on every step, so J*(T) = w / (1 + w T) + c T exactly."""
    return so.HybridProblem(
        [so.Phase(lambda x, u, p: u, lambda x, u, p: p["r"] * u @ u, N, T)], [],
        lambda x, p: p["w"] * (x[0] - 1.0) ** 2, 1, 1, x0=np.zeros(1),
        params={"w": w, "c": c, "r": 1.0}, duration_cost=lambda d, p: p["c"] * jnp.sum(d),
        integrator="euler")


def solved(prob, v=None, us=None, tol=1e-14, temporal_options=None):
    data = prob.data()
    _, layout, _, _ = temporal_options_module.resolve(
        prob, temporal_options or so.TemporalOptions(), data)
    v = loop.jit_pack(layout, data) if v is None else v
    us = initial_controls(prob, None) if us is None else us
    opts = traced_options(so.ILQROptions(tol=tol, max_iter=500))
    st = loop.inner_solve(prob, layout, v, data, us, opts, *loop.zero_policy(prob, us))
    # the envelope gradient by reverse mode through the rollout, independent of the adjoint
    # recursion of the augmented model that the outer loop uses
    return layout, data, v, st, temporal.outer_gradient(prob, layout, v, data, st.us)


def test_exact_hessian_matches_the_analytic_optimal_cost():
    w, c, T = 4.0, 0.3, 1.0
    prob = integrator_problem(w, c, T)
    layout, data, v, st, g = solved(prob)
    assert float(st.cost) == pytest.approx(w / (1 + w * T) + c * T, rel=1e-12)
    dJ = -w ** 2 / (1 + w * T) ** 2 + c                 # dJ*/dT
    d2J = 2 * w ** 3 / (1 + w * T) ** 3                 # d2J*/dT2
    grad, H, failed = temporal.optimal_cost_derivatives(prob, layout, v, data, st)
    assert not bool(failed)
    # v = log T: dJ/dv = T J', d2J/dv2 = T^2 J'' + T J'
    assert float(g[0]) == pytest.approx(T * dJ, rel=1e-10)        # envelope gradient
    assert float(grad[0]) == pytest.approx(T * dJ, rel=1e-10)     # augmented backward pass
    assert float(H[0, 0]) == pytest.approx(T ** 2 * d2J + T * dJ, rel=1e-8)
    # iLQR's Gauss-Newton model misses the u*dt curvature of the step: here it even has the
    # wrong sign, which is why the outer Newton matrix keeps the second-order terms
    _, H_gn, _ = temporal.optimal_cost_derivatives(prob, layout, v, data, st, second_order=False)
    assert float(H_gn[0, 0]) < 0 < float(H[0, 0])


def test_exact_hessian_matches_differences_of_the_envelope_gradient_across_a_switch():
    prob = two_phase(N=(40, 40))
    layout, data, v, st, g = solved(prob, tol=1e-13)
    grad, H, failed = temporal.optimal_cost_derivatives(prob, layout, v, data, st)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(g), rtol=1e-6, atol=1e-8)
    h = 1e-4
    cols = []
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        gp = solved(prob, v + e, st.us, tol=1e-13)[4]
        gm = solved(prob, v - e, st.us, tol=1e-13)[4]
        cols.append((np.asarray(gp) - np.asarray(gm)) / (2 * h))
    H_fd = np.stack(cols, axis=1)
    np.testing.assert_allclose(np.asarray(H), 0.5 * (H_fd + H_fd.T), rtol=2e-3,
                               atol=2e-3 * np.max(np.abs(H_fd)))


def two_phase_solves(**variant):
    """The two-phase problem solved with the default outer loop and with ``variant``."""
    prob = two_phase(N=(60, 60))
    return (so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(tol=1e-7)),
            so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(tol=1e-7, **variant)))


def test_inexact_inner_solves_reach_the_exact_outer_optimum():
    loose, exact = two_phase_solves(inexact_tol=None)
    np.testing.assert_allclose(loose.durations, exact.durations, rtol=1e-4)
    assert loose.cost == pytest.approx(exact.cost, rel=1e-6)
    assert loose.status == exact.status == so.Status.CONVERGED
    assert loose.iterations <= exact.iterations   # far fewer on the swing (benchmarks)


def test_batched_line_search_takes_the_steps_of_sequential_backtracking(monkeypatch):
    from stiffopt.experiments import brachiation as bx
    prob = bx.swing_problem(N=40)
    data = prob.data()
    opts = traced_options(bx.SOLVER_OPTIONS)
    runs = []
    for width in (1, 4):
        monkeypatch.setattr(ilqr, "LINE_SEARCH_WIDTH", width)
        step = jax.jit(ilqr.ilqr_step, static_argnums=0)      # traced afresh for this width
        st = ilqr.jit_init(prob, data, initial_controls(prob, None), opts)
        alphas = []
        for _ in range(12):
            st = step(prob, data, st, opts)
            alphas.append(float(st.alpha))
        runs.append((alphas, float(st.cost)))
    assert runs[0][0] == runs[1][0]
    assert any(0 < a < 1 for a in runs[0][0])         # some steps did backtrack
    assert runs[0][1] == pytest.approx(runs[1][1], rel=1e-12)


def test_identity_start_of_the_outer_loop_reaches_the_same_optimum():
    newton, plain = two_phase_solves(exact_hessian=False)
    np.testing.assert_allclose(newton.durations, plain.durations, rtol=1e-4)
    assert newton.info["temporal"]["exact_hessian"] and not plain.info["temporal"]["exact_hessian"]
    # the Newton start needs fewer outer iterations on this (nearly quadratic) problem
    assert newton.info["outer_iterations"] < plain.info["outer_iterations"]


def test_adjoint_gradient_matches_reverse_mode_with_resets_and_free_params():
    """The outer loop's gradient (adjoint recursion of the augmented model) against reverse
    mode through the rollout, at a non-converged trajectory (random controls): the two
    agree for any controls, not only at an optimum."""
    from stiffopt.experiments import brachiation as bx
    cases = [(two_phase(N=(30, 20)), so.TemporalOptions()),
             (bx.swing_problem(N=40, fixed_stiffness=True),
              so.TemporalOptions(free_params=("u2",), param_bounds={"u2": (0.0, 1.5)}))]
    rng = np.random.default_rng(3)
    for prob, t in cases:
        data = prob.data()
        _, layout, _, _ = temporal_options_module.resolve(prob, t, data)
        data = data._replace(params=variables.with_floats(data.params, layout.param_names))
        v = loop.jit_pack(layout, data) + 0.05
        us = tuple(jnp.asarray(rng.uniform(0.1, 0.5, size=(n, prob.control_dim)))
                   for n in prob.num_steps)
        st = ilqr.jit_init(prob, variables.unpack(layout, v, data), us,
                           traced_options(so.ILQROptions()))
        g, H, ok, _ = sensitivities.jit_outer_derivatives(prob, layout, True, v, data, st,
                                                          traced_options(so.ILQROptions()),
                                                          jnp.asarray(False))
        ref = temporal.outer_gradient(prob, layout, v, data, st.us)
        assert g.shape == (len(layout.free_idx) + len(layout.param_names),)
        np.testing.assert_allclose(np.asarray(g), np.asarray(ref), rtol=1e-9,
                                   atol=1e-12 * float(jnp.max(jnp.abs(ref))))
        assert not bool(ok) and np.array_equal(np.asarray(H), np.eye(g.shape[0]))


def test_solutions_carry_the_gains_of_their_final_trajectory():
    """The gains of the last (gains-only) iLQR step equal a separate recomputation at the
    final trajectory, for fixed and free timing."""
    prob = two_phase(N=(30, 20))
    for sol in (so.solve(prob), so.solve_spatiotemporal(prob)):
        data = prob.data(durations=sol.durations)
        st = ilqr.jit_init(prob, data, tuple(jnp.asarray(u) for u in sol.u),
                           traced_options(so.ILQROptions()))
        np.testing.assert_allclose(np.concatenate([a.ravel() for a in st.xs]),
                                   np.concatenate([a.ravel() for a in sol.x]), atol=1e-12)
        d = ilqr.derivatives(prob, data, st.xs, st.us)       # a separate backward pass, mu = 0
        _, L, *_ = ilqr.backward_pass(prob, data, d, st.us, st.l, 0.0)
        for a, b in zip(L, sol.gains):
            assert np.max(np.abs(b)) > 0
            np.testing.assert_allclose(b, np.asarray(a), rtol=1e-6, atol=1e-9)


def test_both_modes_of_the_step_curvature_give_the_same_exact_hessian(monkeypatch):
    """The costate-weighted curvature is taken forward-over-reverse from
    REVERSE_HESSIAN_FROM inputs on, forward-over-forward below: the same Hessian of J*."""
    prob = two_phase(N=(30, 30))
    layout, data, v, st, _ = solved(prob, tol=1e-13)
    out = {}
    for threshold in (0, 10 ** 6):          # every step reverse / every step forward
        monkeypatch.setattr(sensitivities, "REVERSE_HESSIAN_FROM", threshold)
        g, H, failed = temporal.optimal_cost_derivatives(prob, layout, v, data, st)
        assert not bool(failed)
        out[threshold] = (np.asarray(g), np.asarray(H))
    np.testing.assert_allclose(out[0][0], out[10 ** 6][0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(out[0][1], out[10 ** 6][1], rtol=1e-10,
                               atol=1e-12 * np.abs(out[0][1]).max())
    assert np.abs(out[0][1]).max() > 0


def test_skipping_the_gradient_at_the_outer_cap_keeps_the_solution():
    """gradient_at_cap=False skips only the derivatives after the last outer iteration:
    the same timing, controls and cost, the gradient not computed (NaN where the last step
    was kept), and the cap's status."""
    prob = two_phase(N=(40, 40))
    runs = [so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(
        max_outer=2, gradient_at_cap=flag)) for flag in (True, False)]
    full, cut = runs
    assert full.info["outer_iterations"] == cut.info["outer_iterations"] == 2
    np.testing.assert_array_equal(full.durations, cut.durations)
    assert full.cost == cut.cost
    for a, b in zip(full.u, cut.u):
        np.testing.assert_array_equal(a, b)
    assert cut.status == so.Status.MAX_ITERATIONS
    g_full, g_cut = np.asarray(full.info["gradient"]), np.asarray(cut.info["gradient"])
    assert np.all(np.isfinite(g_full))
    # the last step was kept here, so its gradient is unknown: NaN, never a stale value
    assert np.all(np.isnan(g_cut))
    assert cut.info["temporal"]["gradient_at_cap"] is False
    with pytest.raises(ValueError, match="gradient_at_cap"):
        so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(gradient_at_cap="no"))


def test_a_given_initial_hessian_starts_the_quasi_newton_matrix_in_place_of_the_exact_one():
    """initial_hessian replaces the exact Hessian at the start: given the one the first solve
    computes (``info["outer_hessian"]`` of a one-step solve, whose matrix no BFGS update
    changed), the same first step to rounding; given four times that matrix, a step of a
    quarter of it (the same gradient, a trust radius that does not bind); malformed or
    indefinite matrices, other methods and the batch are refused by name."""
    prob = two_phase(N=(40, 40))

    def one(H=None, method="quasi-newton"):
        return so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(
            method=method, max_outer=1, gradient_at_cap=False, trust_radius=2.0,
            initial_hessian=H))
    exact = one()
    H = np.asarray(exact.info["outer_hessian"])
    assert H.shape == (2, 2) and np.all(np.isfinite(H))
    np.testing.assert_allclose(H, H.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(H) > 0)
    nominal = np.log(np.asarray(prob.data().durations))
    step = np.log(exact.durations) - nominal
    assert np.max(np.abs(step)) > 1e-3          # the first step was taken (kept)
    same = one(H)
    np.testing.assert_allclose(np.log(same.durations) - nominal, step, rtol=1e-8, atol=1e-12)
    assert same.cost == pytest.approx(exact.cost, rel=1e-10)
    assert same.info["temporal"]["initial_hessian"] == H.tolist()
    quarter = one(4.0 * H)
    np.testing.assert_allclose(np.log(quarter.durations) - nominal, 0.25 * step, rtol=1e-6,
                               atol=1e-12)
    for bad in (np.eye(3), -H, np.array([[1.0, 0.5], [0.0, 1.0]]),
                np.array([[np.nan, 0.0], [0.0, 1.0]]), "H"):
        with pytest.raises(ValueError, match="initial_hessian"):
            one(bad)
    with pytest.raises(ValueError, match="initial_hessian"):
        one(H, method="gradient")
    data = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), prob.data())
    with pytest.raises(ValueError, match="initial_hessian"):
        so.solve_spatiotemporal_batch(prob, data, [np.zeros((2, 40, 1))] * 2,
                                      temporal=so.TemporalOptions(initial_hessian=H))


def test_without_the_final_resolve_the_kept_inner_solve_is_the_result():
    """final_resolve=False: the kept inner solve (cut at its max_iter) is returned as it is,
    with its feedback gains: the same timing, the cost of the outer loop's last row, fewer
    iterations, and the inner status says it stopped at its cap; the default solves it
    again and ends lower."""
    from stiffopt.experiments import brachiation as bx
    prob = bx.swing_problem(N=40)
    runs = {flag: so.solve_spatiotemporal(
        prob, options=bx.SOLVER_OPTIONS._replace(max_iter=3),
        temporal=so.TemporalOptions(max_outer=2, final_resolve=flag)) for flag in (True, False)}
    full, kept = runs[True], runs[False]
    np.testing.assert_array_equal(full.durations, kept.durations)
    assert kept.cost == pytest.approx(kept.history[-1]["cost"], rel=1e-12)
    assert kept.info["inner_status"] == "MAX_ITERATIONS"
    assert kept.iterations < full.iterations
    assert full.cost < kept.cost
    assert all(np.all(np.isfinite(L)) and np.any(L != 0) for L in kept.gains)
    assert kept.info["temporal"]["final_resolve"] is False
    with pytest.raises(ValueError, match="final_resolve"):
        so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(final_resolve="no"))
