"""solve_multistart on a problem whose optimal cost has two known valleys in T.

The problem: x' = u, x(0) = 0, running cost u^2, no terminal cost, and the duration cost
c(T) = 1 + (s^2 - 1)^2 + 0.3 s with s = log T. The controls' optimum is u = 0 at every T,
so J*(T) = c(T) exactly: two local minima, where 4 s (s^2 - 1) + 0.3 = 0 at s < 0 (the
better one) and at s > 0.
"""
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt import temporal
from stiffopt.hybrid import batch_data
from stiffopt.multistart import duration_grid
from stiffopt.status import Status


def _dyn(x, u, p):
    return u


def _run(x, u, p):
    return u @ u


def _term(x, p):
    return 0.0 * x[0]


def _dur(d, p):
    s = jnp.log(d[0])
    return 1.0 + (s ** 2 - 1.0) ** 2 + p["tilt"] * s


def _problem():
    return so.HybridProblem([so.Phase(_dyn, _run, 10, 1.0)], [], _term, 1, 1, x0=np.zeros(1),
                            params={"tilt": 0.3}, duration_cost=_dur)


def _valleys(tilt=0.3):
    r = np.roots([4.0, 0.0, -4.0, tilt]).real
    s = np.sort(r)[[0, 2]]                      # the two minima (the middle root is a maximum)
    return np.exp(s), 1.0 + (s ** 2 - 1.0) ** 2 + tilt * s


def test_multistart_finds_both_valleys_and_returns_the_better():
    T_opt, J_opt = _valleys()
    res = so.solve_multistart(_problem(), starts=6, span=3.0)
    assert len(res.optima) == 2, res.optima
    for opt, T, J in zip(res.optima, T_opt, J_opt):       # best first
        assert opt.durations[0] == pytest.approx(T, rel=1e-3)
        assert opt.cost == pytest.approx(J, rel=1e-6)
        assert opt.status == so.Status.CONVERGED
        # its gradient, dJ*/ds of the analytic J*(s) = 1 + (s^2 - 1)^2 + tilt s: zero there
        assert abs(opt.gradient[0]) < 1e-3 and opt.gradient.shape == (1,)
    assert res.gradients.shape == (6, 1) and res.optima[0].params == {}
    s = np.log(res.durations[:, 0])
    np.testing.assert_allclose(res.gradients[:, 0], 4 * s * (s ** 2 - 1) + 0.3, atol=1e-3)
    assert res.best.durations[0] == pytest.approx(T_opt[0], rel=1e-3)
    assert res.best.cost == pytest.approx(J_opt[0], rel=1e-6)
    assert res.best.status == so.Status.CONVERGED
    # every start below the barrier (s < the middle root) ends in the better valley
    s_mid = np.sort(np.roots([4.0, 0.0, -4.0, 0.3]).real)[1]
    left = np.log(res.starts[:, 0]) < s_mid
    assert set(np.flatnonzero(left)) == set(res.optima[0].starts)


def test_multistart_other_start_values_do_not_recompile():
    prob = _problem()
    so.solve_multistart(prob, starts=np.array([[0.4], [2.5]]))
    fns = (temporal.inner.inner_solve, temporal.sensitivities.jit_outer_derivatives,
           temporal.loop.propose, temporal.loop.accept)
    before = [f._cache_size() for f in fns]
    res = so.solve_multistart(prob, starts=np.array([[0.5], [2.0]]),
                              u_init=np.full(1, 0.1))
    assert [f._cache_size() for f in fns] == before
    assert len(res.optima) == 2


def test_multistart_rejects_starts_outside_the_duration_box():
    with pytest.raises(ValueError, match="starts: expected durations within"):
        so.solve_multistart(_problem(), starts=np.array([[5.0]]))
    with pytest.raises(ValueError, match=r"starts: expected an \(S, 1\) array"):
        so.solve_multistart(_problem(), starts=np.ones((2, 2)))


def test_multistart_reports_every_starts_status_and_beta_against_the_nominal():
    """Per-start statuses (a start whose outer loop is cut at max_outer = 2 says so), and
    the best solution's beta relative to the problem's nominal duration (1 s), not to the
    optimum it was re-solved from."""
    T_opt, _ = _valleys()
    res = so.solve_multistart(_problem(), starts=np.array([[0.4], [2.5]]))
    assert [s.name for s in res.statuses] == ["CONVERGED", "CONVERGED"]
    assert res.best.beta == pytest.approx(1.0 / res.best.durations)
    assert res.best.durations[0] == pytest.approx(T_opt[0], rel=1e-3)
    cut = so.solve_multistart(_problem(), starts=np.array([[0.3], [0.9]]),
                              temporal=so.TemporalOptions(max_outer=2))
    assert len(cut.statuses) == 2 and Status.MAX_ITERATIONS in cut.statuses
    for o in cut.optima:
        assert o.status == cut.statuses[o.starts[0]]


def test_multistart_refuses_repeated_starts():
    with pytest.raises(ValueError, match="starts: expected distinct start durations"):
        so.solve_multistart(_problem(), starts=np.array([[2.0], [2.0]]))
    with pytest.raises(ValueError, match="span: expected"):
        duration_grid(_problem(), 4, span=1.0)


def test_batch_elements_keep_their_own_nominal_and_duration_box():
    """Two elements of one batch with nominal T 1 s and 3 s (boxes [0.25, 4] and [0.75,
    12]): the second element's optimum, at about 8.4 s, lies in its own box only. Each
    element ends where it ends solved alone, in both batch modes."""
    prob = _problem()
    data = batch_data(prob.data(), 2, durations=jnp.array([[1.0], [3.0]]))
    data = data._replace(params={"tilt": jnp.array([0.3, -30.0])})
    us = (jnp.zeros((2, 10, 1)),)
    alone = [so.solve_spatiotemporal(prob, np.zeros(1), durations=np.array([T]),
                                     params={"tilt": tilt}, progress=False)
             for T, tilt in ((1.0, 0.3), (3.0, -30.0))]
    assert alone[1].durations[0] > 4.0
    for mode in ("loop", "vmap"):
        st, durs = so.solve_spatiotemporal_batch(prob, data, us, mode=mode)
        for b in range(2):
            assert durs[b, 0] == pytest.approx(alone[b].durations[0], rel=1e-6), mode
            assert float(st.cost[b]) == pytest.approx(alone[b].cost, rel=1e-9), mode


def test_batch_refuses_controls_of_another_shape_or_count():
    prob = _problem()
    data = batch_data(prob.data(), 3)
    with pytest.raises(ValueError, match=r"u_init_batch\[0\]: expected shape \(3, 10, 1\)"):
        so.solve_spatiotemporal_batch(prob, data, (jnp.zeros((2, 10, 1)),))
    with pytest.raises(ValueError, match=r"u_init_batch\[0\]: expected shape \(3, 10, 1\)"):
        so.solve_batch(prob, data, (jnp.zeros((3, 7, 1)),))
    with pytest.raises(ValueError, match="u_init_batch: expected one array per phase"):
        so.solve_batch(prob, data, (jnp.zeros((3, 10, 1)),) * 2)
    with pytest.raises(ValueError, match=r"u_init_batch\[0\]: expected finite"):
        so.solve_batch(prob, data, (jnp.full((3, 10, 1), jnp.nan),))


def test_optima_carry_the_values_of_their_free_parameters():
    """With free_params the optima said nothing of where the parameters ended (only
    best.params did; a new user's check, session 35)."""
    f = lambda x, u, p: jnp.array([x[1], p["g"] * u[0]])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u + p["g"] ** 2, 20, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2), params={"g": 1.0},
                            duration_cost=lambda d, p: jnp.sum(d))
    res = so.solve_multistart(prob, starts=3, span=1.5, temporal=so.TemporalOptions(
        free_params=("g",), param_bounds={"g": (0.5, 1.5)}))
    best = res.optima[0]
    assert set(best.params) == {"g"} and 0.5 < best.params["g"] < 1.5
    assert best.params["g"] == pytest.approx(float(res.best.params["g"]), rel=1e-5)
