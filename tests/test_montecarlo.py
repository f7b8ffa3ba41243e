"""Batched perturbed rollouts (stiffopt.montecarlo): exactness at zero perturbation, shifted
switching instants, state-triggered switching, parameter sampling, and that the feedback
law does what it is for (holds an unstable plant that the open-loop commands lose)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt.montecarlo import (perturbed_rollouts, sample_parameters, success_interval,
                                 success_rate)

import lq


def _batch(params, B):
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a), (B,) + jnp.shape(a)),
                                  params)


@pytest.fixture(scope="module")
def switched():
    rng = np.random.default_rng(3)
    prob = lq.switched_problem(lq.random_params(rng, 3, 2), rng.normal(size=3), N=(10, 8),
                               integrator="rk4")
    return prob, so.solve(prob)


@pytest.mark.parametrize("feedback", [False, True])
def test_zero_perturbation_reproduces_the_plan(switched, feedback):
    prob, sol = switched
    ends = perturbed_rollouts(prob, sol, _batch(prob.data().params, 2), feedback=feedback,
                              substeps=1)
    for j in range(2):
        np.testing.assert_allclose(ends[:, j], np.broadcast_to(sol.x[j][-1], (2, 3)),
                                   rtol=1e-9, atol=1e-9)


def _ramp_problem(N=10, T=1.0):
    """x' = u (scalar): with u = 1 on every step, x(t) = t."""
    return so.HybridProblem([so.Phase(_ramp_f, _ramp_h, N, T)], [], _ramp_phi, 1, 1,
                            x0=np.zeros(1), params={"c": 0.55})


def _ramp_f(x, u, p):
    return u


def _ramp_h(x, u, p):
    return 0.0 * x[0]


def _ramp_phi(x, p):
    return 0.0 * x[0]


def _ramp_guard(x, p):
    return x[0] - p["c"]


def _ramp_solution(prob):
    N, T = prob.num_steps[0], float(prob.durations[0])
    t = np.linspace(0, T, N + 1)
    return so.Solution(x=(t[:, None],), u=(np.ones((N, 1)),), gains=(np.zeros((N, 1, 1)),),
                       t=(t,), durations=np.array([T]), cost=0.0,
                       cost_terms={}, status=so.Status.CONVERGED, message="", iterations=0)


def test_shifted_switching_holds_the_last_command_or_cuts_the_phase():
    prob = _ramp_problem()
    sol = _ramp_solution(prob)
    shifts = np.array([[3], [0], [-4]])
    ends = perturbed_rollouts(prob, sol, _batch(prob.data().params, 3), feedback=False,
                              shifts=shifts)
    np.testing.assert_allclose(ends[:, 0, 0], [1.3, 1.0, 0.6], atol=1e-12)


def test_state_triggered_switching_stops_at_the_guard():
    prob = _ramp_problem()
    sol = _ramp_solution(prob)
    params = _batch(prob.data().params, 3)
    params["c"] = jnp.array([0.55, 0.83, 1.25])          # the last one is never reached
    ends, steps, fired = perturbed_rollouts(prob, sol, params, feedback=False,
                                            guards=(_ramp_guard,), max_extra=2,
                                            return_events=True)
    np.testing.assert_allclose(ends[:2, 0, 0], [0.55, 0.83], atol=1e-12)  # exact: x is linear
    np.testing.assert_array_equal(fired[:, 0], [True, True, False])
    np.testing.assert_array_equal(steps[:, 0], [6, 9, 12])
    assert ends[2, 0, 0] == pytest.approx(1.2)           # ran N + max_extra steps
    # without return_events a guard that never fired is said (its state looked like a switch)
    with pytest.warns(UserWarning, match=r"guard never fired for 1 of 3 samples in phase 0"):
        again = perturbed_rollouts(prob, sol, params, feedback=False, guards=(_ramp_guard,),
                                   max_extra=2)
    np.testing.assert_array_equal(again, ends)


def test_sample_parameters_scales_only_the_named_leaves():
    from stiffopt.models.brachiator import BrachiatorParams
    base = {"robot": BrachiatorParams(), "w": 2.0}
    batch, factors = sample_parameters(base, {"robot.m1": 0.1, "w": 0.5}, 400, seed=1)
    m1 = np.asarray(batch["robot"].m1)
    assert m1.shape == (400,)
    assert np.all((m1 >= 1.39 * 0.9) & (m1 <= 1.39 * 1.1)) and m1.std() > 0.02
    np.testing.assert_allclose(np.asarray(batch["robot"].m2), 0.527)
    np.testing.assert_allclose(np.asarray(batch["w"]), 2.0 * factors["w"])
    with pytest.raises(ValueError, match="no parameter named"):
        sample_parameters(base, {"robot.mass": 0.1}, 4)


def test_bad_arguments_are_reported(switched):
    prob, sol = switched
    pb = _batch(prob.data().params, 2)
    with pytest.raises(ValueError, match="shifts"):
        perturbed_rollouts(prob, sol, pb, feedback=True, shifts=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="guards"):
        perturbed_rollouts(prob, sol, pb, feedback=True, guards=(lq.phi,))
    assert success_rate(np.array([[0.001, np.nan], [0.001, 0.002]]), 0.01) == 0.5


def _unstable_f(x, u, p):
    return p["a"] * x + u


def _unstable_h(x, u, p):
    return x @ x + 0.01 * u @ u


def _unstable_phi(x, p):
    return 100.0 * (x - 1.0) @ (x - 1.0)


def test_feedback_law_holds_an_unstable_plant_that_open_loop_loses():
    prob = so.HybridProblem([so.Phase(_unstable_f, _unstable_h, 100, 2.0)], [], _unstable_phi,
                            1, 1, x0=np.array([0.5]), params={"a": 2.0}, integrator="rk4")
    sol = so.solve(prob)
    pb, _ = sample_parameters(prob.data().params, {"a": 0.1}, 64, seed=0)
    err = {}
    for fb in (False, True):
        ends = perturbed_rollouts(prob, sol, pb, feedback=fb)
        err[fb] = np.abs(ends[:, 0, 0] - sol.x[0][-1, 0])
    assert np.median(err[True]) < 0.1 * np.median(err[False])
    assert np.all(err[True] <= err[False] + 1e-9)


def _ramp_reset(x, p):
    return jnp.zeros_like(x)


def test_event_simulation_arms_late_and_records_pre_reset_states():
    from stiffopt.simulate import EventPhase, simulate_events

    def guard(x, p):        # crosses upwards at x = 0.2 and again at x = 0.6 (|x - 0.4| = 0.2)
        return (x[0] - 0.4) ** 2 - 0.04

    ph = EventPhase(_ramp_f, guard, 1.0, _ramp_reset)
    pol = lambda j, t, x: np.ones(1)  # noqa: E731
    early = simulate_events([ph], np.array([0.3]), pol, {}, t_end=1.0, max_events=1,
                            control_dt=0.1)
    late = simulate_events([ph], np.array([0.3]), pol, {}, t_end=1.0, max_events=1,
                           control_dt=(0.1,), arm_after=0.35)
    assert early["events"][0][0] == pytest.approx(0.3, abs=1e-8)     # x = 0.6 after 0.3 s
    np.testing.assert_allclose(early["event_states"], [[0.6]], atol=1e-8)
    assert early["x"][-1, 0] == 0.0                                   # reset applied after
    assert late["events"] == []                                       # armed after the crossing
    with pytest.raises(ValueError, match="control_dt"):
        simulate_events([ph], np.array([0.3]), pol, {}, t_end=1.0, control_dt=0.0)


def test_the_success_interval_is_wilsons_score_interval():
    """Against the closed form of the Wilson score interval (z = 1.96 for 95 %), which
    SciPy's binomtest is not written from: k = 0, 79 and 100 of 100, 3 of 8; and a rate
    that is not a count out of n is refused rather than rounded."""
    z = 1.959963984540054
    for k, n in ((0, 100), (79, 100), (100, 100), (3, 8)):
        p = k / n
        mid = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        np.testing.assert_allclose(success_interval(p, n), (mid - half, mid + half),
                                   atol=1e-12)
    with pytest.raises(ValueError, match="not a count out of 8"):
        success_interval(0.5001, 8)
    with pytest.raises(ValueError, match="at least one sample"):
        success_interval(0.0, 0)


def test_success_rate_of_one_error_per_sample_and_bad_tolerance():
    """A 1-D array is one error per sample (reducing it over the samples gave 0 or 1)."""
    assert success_rate(np.array([0.001, 0.5, 0.002, 0.003]), 0.01) == 0.75
    assert success_rate(np.array([0.001, np.nan]), 0.01) == 0.5
    for tol in (float("nan"), -1.0):
        with pytest.raises(ValueError, match="tol"):
            success_rate(np.array([0.001]), tol)
    with pytest.raises(ValueError, match="errors"):
        success_rate(np.zeros((0,)), 0.01)


def test_a_plan_of_another_grid_or_a_negative_extra_is_refused(switched):
    prob, sol = switched
    import dataclasses
    other = so.solve(prob.replace(phases=[dataclasses.replace(prob.phases[0], num_steps=9),
                                          prob.phases[1]]), options=so.ILQROptions(max_iter=2))
    with pytest.raises(ValueError, match="sol: expected a solution of the problem's grid"):
        perturbed_rollouts(prob, other, _batch(prob.data().params, 2), feedback=True)
    with pytest.raises(ValueError, match="max_extra"):
        perturbed_rollouts(prob, sol, _batch(prob.data().params, 2), feedback=True,
                           max_extra=-5)


def test_a_spread_that_could_make_a_parameter_negative_is_refused():
    for s in (1.5, float("nan"), -0.1):
        with pytest.raises(ValueError, match="spread"):
            sample_parameters({"m": 1.0}, {"m": s}, 5)
