"""Wrong answers that were reported as success (found by a review; each test but the first
fails on the code before its fix): the box QP against every active set, a NaN gradient
taken for stationarity,
options silently dropped by the sequential solve, a state guess read against the wrong
first state, callables whose output shapes were not checked."""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt.boxqp import box_qp
from stiffopt.driver import EachStep
from stiffopt.riccati import stationarity
from stiffopt import sequential


def _brute_box_qp(H, g, lo, hi):
    """The minimum of 0.5 x'Hx + g'x on the box by enumerating every active set."""
    m, best = len(g), None
    for combo in itertools.product(range(3), repeat=m):
        x = np.zeros(m)
        free = [i for i in range(m) if combo[i] == 2]
        for i in range(m):
            if combo[i] < 2:
                x[i] = (lo, hi)[combo[i]][i]
        fixed = [i for i in range(m) if combo[i] < 2]
        if free:
            rhs = -(g[free] + (H[np.ix_(free, fixed)] @ x[fixed] if fixed else 0.0))
            x[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        if np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12):
            f = 0.5 * x @ H @ x + g @ x
            best = f if best is None else min(best, f)
    return best


def test_box_qp_reaches_the_minimum_from_a_warm_start_where_H_is_well_conditioned():
    """Eigenvalues of H in [0.1, 100], a warm start inside the box: the minimum of every
    active set (below 1e-2 of the largest the 12-halving line search can stop short: the
    known limit in stiffopt.boxqp's docstring, measured in docs/findings.md)."""
    rng = np.random.default_rng(7)
    jb = jax.jit(box_qp)
    wrong = 0
    for _ in range(200):
        m = int(rng.integers(2, 5))
        Q = np.linalg.qr(rng.normal(size=(m, m)))[0]
        H = Q @ np.diag(np.exp(rng.uniform(np.log(1e-1), np.log(100.0), m))) @ Q.T
        g, lo, hi = 10.0 * rng.normal(size=m), -rng.uniform(0.1, 2, m), rng.uniform(0.1, 2, m)
        x = np.asarray(jb(jnp.asarray(H), jnp.asarray(g), jnp.asarray(lo), jnp.asarray(hi),
                          jnp.asarray(rng.uniform(lo, hi))).x)
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        fb = _brute_box_qp(H, g, lo, hi)
        wrong += (0.5 * x @ H @ x + g @ x - fb) > 1e-6 * max(1.0, abs(fb))
    assert wrong == 0


@jax.custom_jvp
def _broken(x):
    """(x - 1)^2 with a NaN derivative (a finite value, a NaN gradient)."""
    return jnp.sum((x - 1.0) ** 2)


@_broken.defjvp
def _broken_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return _broken(x), jnp.sum(jnp.full_like(x, jnp.nan) * t)


def test_a_nan_gradient_is_non_finite_not_converged():
    assert np.isnan(float(stationarity(jnp.nan, jnp.nan)))
    prob = so.HybridProblem([so.Phase(lambda x, u, p: u, lambda x, u, p: jnp.sum(u ** 2), 5,
                                      1.0)], [], lambda x, p: _broken(x), 1, 1, x0=np.zeros(1))
    sol = so.solve(prob, np.zeros((5, 1)))
    assert sol.status == so.Status.NON_FINITE, sol.status
    assert "local model" in sol.message and sol.cost == pytest.approx(1.0)


def _one_free_component():
    f = lambda x, u, p: jnp.array([x[1] * u[0], 0.0])  # noqa: E731
    return so.HybridProblem([so.Phase(f, lambda x, u, p: 0.1 * u @ u, 10, 1.0)], [],
                            lambda x, p: 10.0 * (x[0] - 1.0) ** 2, 2, 1,
                            x0=np.array([0.0, 0.5]), free_initial=(1,))


def test_a_state_guess_with_free_first_state_components_is_refused():
    """The rollout started from the guess's first node: the given x0 was ignored and the
    first gap reported closed."""
    xg = np.zeros((11, 2))
    xg[:, 0], xg[:, 1] = np.linspace(0.3, 1.0, 11), 0.5
    with pytest.raises(ValueError, match="x_init: expected None with problem.free_initial"):
        so.solve(_one_free_component(), np.full(1, 0.1), x_init=xg)


def _two_phases():
    f = lambda x, u, p: jnp.array([x[1], u[0] - jnp.sin(x[0])])  # noqa: E731
    h = lambda x, u, p: 0.01 * u[0] ** 2 + (x[0] - 1.0) ** 2  # noqa: E731
    return so.HybridProblem([so.Phase(f, h, 20, 1.0), so.Phase(f, h, 20, 1.0)],
                            [so.Transition()],
                            lambda x, p: 10.0 * jnp.sum((x - jnp.array([2.0, 0.0])) ** 2),
                            2, 1, x0=np.zeros(2))


def test_the_sequential_solve_refuses_what_it_would_drop_and_stops_on_ctrl_c(monkeypatch):
    with pytest.raises(ValueError, match="free_initial"):
        so.solve_sequential(_one_free_component())
    with pytest.raises(ValueError, match="temporal: only with optimize_durations"):
        so.solve_sequential(_two_phases(), temporal=so.TemporalOptions())
    real, calls = sequential.solve, []

    def interrupted_first(sub, u, **kw):       # Ctrl-C during the first phase's solve
        calls.append(1)

        def ctrl_c(state):
            if int(state.iteration) >= 1:
                raise KeyboardInterrupt
        return real(sub, u, callbacks=[EachStep(ctrl_c)] if len(calls) == 1 else [], **kw)
    monkeypatch.setattr(sequential, "solve", interrupted_first)
    sol, parts = so.solve_sequential(_two_phases())
    assert len(calls) == 1 and [p.status for p in parts] == [so.Status.INTERRUPTED]
    assert sol.status == so.Status.INTERRUPTED and sol.info["solved_phases"] == 1


@pytest.mark.parametrize("kw, match", [
    (dict(duration_cost=lambda d, p: 0.5 * d), "duration_cost: expected a scalar"),
    (dict(initial_state=lambda x0, p: jnp.zeros(3)), r"initial_state: expected output of shape \(2,\)"),
    (dict(u_min=np.inf, u_max=np.inf), "u_min/u_max"),
])
def test_callables_and_bounds_that_would_fail_deep_inside_a_solve_are_refused(kw, match):
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    with pytest.raises(ValueError, match=match):
        so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 5, 1.0)], [],
                         lambda x, p: x @ x, 2, 1, x0=np.zeros(2), **kw)


# ------------------------------------------- a new user's review (session 34)
def _di(N=12, **kw):
    """A double integrator to rest at 1 (a size of its own in this file)."""
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    return so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, N, 1.0)], [],
                            lambda x, p: p["q"] * ((x[0] - 1.0) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2), params={"q": 100.0, "t": np.zeros(2)}, **kw)


def test_a_refused_policy_call_leaves_the_controller_as_it_was():
    """A phase index out of range or a state of another shape is refused by name before the
    controller changes (it stored the phase first, so every later valid call was refused as
    'phases out of order'); a plan of another grid is refused when the controller is
    built (it ran, compiling every re-plan anew)."""
    prob = _di()
    sol = so.solve(prob)
    ctrl = so.MPCController(prob, sol, so.MPCOptions(max_iter=2))
    x0 = np.zeros(2)
    with pytest.raises(ValueError, match=r"phase: expected an integer in 0..0, received 7"):
        ctrl.policy(7, 0.0, x0)
    with pytest.raises(ValueError, match=r"x: expected a state of shape \(2,\), received shape \(3,\)"):
        ctrl.policy(0, 0.0, np.zeros(3))
    np.testing.assert_array_equal(ctrl.policy(0, 0.0, x0), sol.policy(0, 0.0, x0))
    np.testing.assert_array_equal(ctrl.policy(0, 0.5, x0 + 0.1), sol.policy(0, 0.5, x0 + 0.1))
    with pytest.raises(ValueError, match=r"x: expected a state of shape \(2,\)"):
        sol.policy(0, 0.1, np.zeros(3))
    # a time before the phase began was its first step, silently (session 35's review)
    with pytest.raises(ValueError, match=r"t_in_phase: expected a finite time >= 0"):
        sol.policy(0, -0.5, x0)
    np.testing.assert_array_equal(sol.policy(0, -1e-12, x0), sol.policy(0, 0.0, x0))
    with pytest.raises(ValueError, match=r"plan: expected a solution of the problem's grid"):
        so.MPCController(_di(N=13), sol, so.MPCOptions(max_iter=2))
    with pytest.raises(ValueError, match=r"reset\(\)"):
        ctrl.policy(0, 0.0, x0)            # the same controller run again from the start
    # the re-plan records pool across runs unless reset says otherwise (a new user's
    # timings of three scenarios added up, session 35)
    ctrl.replans.append(object())
    ctrl.reset()
    assert len(ctrl.replans) >= 1
    ctrl.reset(records=True)
    assert ctrl.replans == [] and ctrl.timing()["count"] == 0


def test_an_event_direction_other_than_minus_one_zero_or_one_is_refused():
    """SciPy takes any positive direction for upwards: 2.0 meant otherwise fell through."""
    from stiffopt.simulate import EventPhase
    with pytest.raises(ValueError, match=r"direction: expected -1 .* received 2.0"):
        EventPhase(lambda x, u, p: x, lambda x, p: x[0], 2.0)
    assert EventPhase(lambda x, u, p: x, lambda x, p: x[0], -1.0).direction == -1


def test_float32_outputs_other_params_and_a_float32_jax_are_refused_by_name():
    """Each failed inside the compiled solve with an error naming no argument: a float32
    dynamics (a scan type error), a params override of another shape (a broadcasting error),
    JAX's 64-bit mode turned off after import (an XLA lowering error)."""
    f32 = lambda x, u, p: jnp.array([x[1], u[0]], dtype=jnp.float32)  # noqa: E731
    with pytest.raises(ValueError, match=r"phases\[0\].dynamics: expected float64 output"):
        so.HybridProblem([so.Phase(f32, lambda x, u, p: u @ u, 5, 1.0)], [],
                         lambda x, p: x @ x, 2, 1, x0=np.zeros(2))
    prob = _di()
    with pytest.raises(ValueError, match=r"params\['t'\]: expected shape \(2,\) .* received \(3,\)"):
        so.solve(prob, params={"q": 100.0, "t": np.zeros(3)})
    with pytest.raises(ValueError, match=r"params: expected the structure"):
        so.solve(prob, params={"q": 100.0})
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(ValueError, match="jax_enable_x64: expected True"):
            so.solve(prob)
    finally:
        jax.config.update("jax_enable_x64", True)


def test_a_batch_whose_elements_hybrid_problem_data_would_refuse_is_refused_by_element():
    """The batched solve took its ProblemData as given: a missing or misshapen parameter
    failed inside tracing (KeyError, a broadcasting TypeError), durations of another length
    with an IndexError, and a negative duration or a NaN x0 in one element came back
    NON_FINITE with a message about the initial guess (session 34's review)."""
    from stiffopt.hybrid import batch_data
    prob = _di(N=11)
    data = prob.data()
    us = [np.zeros((2, 11, 1))]
    cases = [
        (dict(params={"q": jnp.full(2, 100.0)}), r"data_batch\[0\]\.params: expected the structure"),
        (dict(params={"q": jnp.full(2, 100.0), "t": jnp.zeros((2, 3))}),
         r"data_batch\[0\]\.params\['t'\]: expected shape \(2,\)"),
        (dict(durations=jnp.asarray([[1.0], [-1.0]])), r"data_batch\[1\]\.durations: expected finite values > 0"),
        (dict(x0=jnp.asarray([[0.0, 0.0], [np.nan, 0.0]])), r"data_batch\[1\]\.x0: expected finite"),
        (dict(x0=jnp.zeros((2, 3))), r"data_batch\[0\]\.x0: expected shape \(2,\)"),
    ]
    for over, match in cases:
        with pytest.raises(ValueError, match=match):
            so.solve_spatiotemporal_batch(prob, batch_data(data, 2, **over), us)


def test_multistart_starts_that_move_a_fixed_duration_are_refused():
    """Each start kept its own value of a duration temporal.free holds fixed, so the
    'distinct optima' compared different problems."""
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    run = lambda x, u, p: u @ u  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, run, 10, 1.0), so.Phase(f, run, 10, 1.0)],
                            [so.Transition()], lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2),
                            2, 1, x0=np.zeros(2), duration_cost=lambda d, p: jnp.sum(d))
    with pytest.raises(ValueError, match=r"starts: expected the nominal duration 1.0 in column 1"):
        so.solve_multistart(prob, np.array([[1.0, 1.0], [1.5, 1.2]]),
                            temporal=so.TemporalOptions(free=(True, False)))


def test_a_duration_left_on_its_bound_is_named_in_the_message_and_info(tmp_path):
    """The outer loop stopped on the default upper bound (4 x nominal) and nothing in the
    status, message or info said so (session 34's review); the note survives save/load."""
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 14, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2))       # no cost on time: longer is always cheaper
    sol = so.solve_spatiotemporal(prob, progress=False)
    assert sol.durations[0] == pytest.approx(4.0)
    assert sol.info["durations_at_bound"] == [[0, "upper", pytest.approx(4.0)]]
    assert "phase 0 at its upper bound 4 s" in sol.message
    so.save_solution(tmp_path / "s", sol)
    back = so.load(tmp_path / "s")
    assert back.info["durations_at_bound"] == sol.info["durations_at_bound"]
    assert back.message == sol.message


def test_the_multiswing_table_shows_the_nominal_robots_rows():
    """The table skipped the nominal rows of the mismatch study, so its batched
    state-triggered 0 of 3 bars at nominal (against the event-based run's 3 of 3) was in
    results.json only (session 34's review)."""
    from stiffopt.report import rows_multiswing
    run = {"J": 1.0, "status": "CONVERGED", "outer_iterations": 1, "final_error_m": 0.0,
           "max_error_m": 0.0}
    res = {"paper": {"T_switch": [1, 2], "T_f": 3, "J": 1.0,
                     "sequential": {"J": 1.0, "final_error_m": 0.0},
                     "multiphase": {"J": 1.0, "final_error_m": 0.0, "max_error_m": 0.0}},
           "fixed_times": {"sequential": run, "multiphase": run}, "T_switch": [1.0, 2.0],
           "T_f": 3.0, "grasp_errors_m": [0.0] * 3, "replay_feedback_errors_m": [0.0] * 3,
           **run, "robustness": {"rows": [
               {"perturbation": "nominal", "controller": "feedback, state-triggered",
                "size": 0.0, "success_rate": 0.0, "grasp_success_rates": [1.0, 0.0, 0.0]}]}}
    rows = [r for r in rows_multiswing(res) if r[0].startswith("nominal robot")]
    assert rows and rows[0][2].startswith("0 % (per grasp 100, 0, 0 %)")


def test_a_converged_solution_names_the_test_that_ended_it(tmp_path):
    """The CONVERGED message listed every criterion of iLQR and of the outer loop, whichever
    fired (session 34's review); it now names the one that did, with its numbers, also in
    info (`stop_test`, and a temporal solve's `inner_stop_test`), and survives save/load."""
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 14, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2), duration_cost=lambda d, p: 2.0 * jnp.sum(d))
    fixed = so.solve(prob)
    assert fixed.status == so.Status.CONVERGED and fixed.info["stop_test"] == "stationarity"
    assert fixed.message.startswith("converged: stationary point") and "outer" not in fixed.message
    sol = so.solve_spatiotemporal(prob, progress=False)
    assert sol.status == so.Status.CONVERGED
    assert (sol.info["stop_test"], sol.info["inner_stop_test"]) == ("quasi-Newton", "stationarity")
    assert "quasi-Newton step and its gradient of J* are small" in sol.message
    assert "the inner solve there: stationary point" in sol.message
    assert "finite-difference" not in sol.message and "stall" not in sol.message
    grad = so.solve_spatiotemporal(prob, progress=False, temporal=so.TemporalOptions(
        method="gradient", learning_rate=0.01))
    assert grad.status == so.Status.CONVERGED and grad.info["stop_test"] == "step"
    assert "gradient step (eq. 30) fell below its tol" in grad.message
    np.testing.assert_allclose(grad.durations, sol.durations, rtol=1e-4)
    # a learning rate far too large for this cost: eq. 30's steps went to the duration box
    # (0.25 s, J 88 against 5.46, MAX_ITERATIONS); a step that raises J* is now rejected
    # and the rate halved (session 35)
    fast = so.solve_spatiotemporal(prob, progress=False, temporal=so.TemporalOptions(
        method="gradient", learning_rate=0.5))
    assert fast.status == so.Status.CONVERGED and fast.cost == pytest.approx(sol.cost, rel=1e-6)
    costs = [h["cost"] for h in fast.history]
    assert all(b <= a for a, b in zip(costs, costs[1:]))         # never above the kept one
    so.save_solution(tmp_path / "s", sol)
    assert so.load(tmp_path / "s").message == sol.message


@pytest.mark.parametrize("mode", ["loop", "vmap"])
def test_a_batched_temporal_solve_is_finished_as_a_single_one(mode):
    """The batch returned each element's last inner solve of the outer loop: at an outer
    cap, a solve at the loose inner tolerance marked CONVERGED, and gains of the step
    before the final trajectory (1.8e-3 off the single solve's; session 35's review). Each
    element is now finished as solve_spatiotemporal finishes its one: the same cost,
    durations and gains, the inner solve at the full tolerance."""
    from stiffopt.hybrid import batch_data
    from stiffopt.ilqr import converged_to
    f = lambda x, u, p: jnp.array([x[1], u[0] - 0.5 * x[0] ** 3])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: 0.5 * u[0] ** 2 + p["w"] * x[0] ** 2,
                                      20, 1.0)], [],
                            lambda x, p: 50.0 * ((x[0] - 1.0) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2), params={"w": 0.1},
                            duration_cost=lambda d, p: 0.5 * jnp.sum(d))
    for T in (so.TemporalOptions(max_outer=2), so.TemporalOptions()):
        st, durs = so.solve_spatiotemporal_batch(prob, batch_data(prob.data(), 2),
                                                 (jnp.zeros((2, 20, 1)),), temporal=T, mode=mode)
        one = so.solve_spatiotemporal(prob, temporal=T, progress=False)
        for b in range(2):
            inner = jax.tree_util.tree_map(lambda a: a[b], st.inner)  # noqa: B023
            assert bool(converged_to(inner, so.ILQROptions().tol))
            np.testing.assert_allclose(durs[b], one.durations, rtol=1e-9)
            assert float(st.cost[b]) == pytest.approx(one.cost, rel=1e-9)
            np.testing.assert_allclose(np.asarray(inner.L[0]), one.gains[0], rtol=1e-6,
                                       atol=1e-9)
            assert so.status.batch_status(int(st.status[b]), int(inner.status)) == one.status


def test_a_gradient_of_the_optimal_cost_that_is_not_finite_is_a_status():
    """A NaN dJ*/dtau (here the duration cost sqrt|T - 1| at T = 1) made every outer step
    NaN and the loop ran to its cap, MAX_ITERATIONS (session 35's review); it is NON_FINITE
    at once, with a message naming the outer gradient."""
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 14, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2),
                            duration_cost=lambda d, p: jnp.sum(jnp.sqrt(jnp.abs(d - 1.0))))
    sol = so.solve_spatiotemporal(prob, progress=False)
    assert sol.status == so.Status.NON_FINITE and sol.info["outer_iterations"] == 0
    assert np.isnan(sol.info["gradient"][0]) and "gradient of J*" in sol.message
    assert np.isfinite(sol.cost)           # the inner solve itself is finite, and kept


def test_replay_refuses_a_solution_of_another_initial_state():
    """replay started from the problem's x0 whatever state the solution started from (a
    batch element, a shortened problem), comparing two different movements (session 35's
    review)."""
    from stiffopt.simulate import replay
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 14, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2))
    sol = so.solve(prob)
    assert replay(prob, sol).cost == pytest.approx(sol.cost, rel=1e-2)     # its own start (Euler, N 14)
    with pytest.raises(ValueError, match="solved for another initial state"):
        replay(prob.replace(x0=np.array([0.1, 0.0])), sol)
    # with params given as well (a loaded solution's path: the check was skipped)
    with pytest.raises(ValueError, match="solved for another initial state"):
        replay(prob.replace(x0=np.array([0.1, 0.0])), sol, params=sol.params)


def test_a_free_parameter_pressing_on_its_bound_does_not_stall_the_durations():
    """The quasi-Newton step moved the durations by the coupling of a parameter's outward
    gradient and the box then clipped the parameter back: a new user's free stiffness on
    its bound ended NO_PROGRESS (38 outer iterations; here 28, at a duration whose own
    gradient was still -0.2), and a stencil at a bound was never usable, so the
    finite-difference mode ran to the cap (session 35). The step holds a variable that
    presses on its bound there (updates.projected_newton); the stencil is one-sided at a
    bound."""
    from stiffopt.temporal import updates
    f = lambda x, u, p: jnp.array([x[1], p["g"] * u[0]])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 20, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2), params={"g": 1.0},
                            duration_cost=lambda d, p: jnp.sum(d))
    sol = so.solve_spatiotemporal(prob, progress=False, temporal=so.TemporalOptions(
        free_params=("g",), param_bounds={"g": (0.5, 1.5)}))
    assert sol.status == so.Status.CONVERGED and sol.params["g"] == pytest.approx(1.5)
    g_T, g_g = sol.info["gradient"]
    assert abs(g_T) < 1e-5 * sol.cost and g_g < 0          # T stationary, g pressing up
    assert sol.info["params_at_bound"] == [["g", "upper", pytest.approx(1.5)]]
    assert "g at its upper bound 1.5" in sol.message
    # with the parameter held at its bound, the same duration and cost
    held = so.solve_spatiotemporal(prob.replace(params={"g": 1.5}), progress=False)
    np.testing.assert_allclose(held.durations, sol.durations, rtol=1e-5)
    assert held.cost == pytest.approx(sol.cost, rel=1e-9)
    # the projected step is the Newton step of the model restricted to the free variables
    H = np.array([[2.0, 0.7, 0.1, 0.2], [0.7, 1.5, -0.3, 0.1], [0.1, -0.3, 1.0, 0.05],
                  [0.2, 0.1, 0.05, 0.8]])
    g = np.array([0.4, -2.0, 0.3, 0.9])
    for active in (np.array([False, True, False, False]), np.array([False, True, False, True]),
                   np.array([True, True, True, True])):
        d = np.asarray(updates.projected_newton(jnp.asarray(np.linalg.inv(H)), jnp.asarray(g),
                                                jnp.asarray(active)))
        F = ~active
        if F.any():
            np.testing.assert_allclose(d[F], -np.linalg.solve(H[np.ix_(F, F)], g[F]),
                                       rtol=1e-10)
        assert np.all(d[active] == 0.0)
    # the gradient rule at a bound: its zero step ends CONVERGED at once (a rejection of the
    # equal cost sent it through two restarts and the finite-difference mode)
    grad = so.solve_spatiotemporal(prob.replace(duration_cost=lambda d, p: -jnp.sum(d)),
                                   progress=False, temporal=so.TemporalOptions(
                                       method="gradient", learning_rate=0.5,
                                       duration_bounds=(0.5, 2.0)))
    assert grad.status == so.Status.CONVERGED and grad.durations[0] == pytest.approx(2.0)
    assert grad.info["outer_iterations"] <= 3 and not grad.info["finite_difference_gradient"]


def test_the_policy_clips_to_the_solves_control_box_by_default(tmp_path):
    """Solution.policy returned u_opt + L (x - x_opt) unclipped unless bounds were passed,
    so a law handed to simulate_events commanded beyond the actuators (session 35's
    review); replay, the Monte-Carlo rollouts and the MPC clip. The box is kept with the
    solution, saved and loaded."""
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 14, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2), u_min=-3.0, u_max=3.0)
    sol = so.solve(prob)
    np.testing.assert_array_equal(sol.bounds[0], [-3.0])
    k = int(np.argmin(np.abs(sol.u[0][:, 0])))      # a step inside the box (its gain acts)
    t = float(sol.t[0][k])
    free = (np.array([-np.inf]), np.array([np.inf]))
    far = max((sol.x[0][k] + d * np.array([1.0, 1.0]) for d in (-50.0, 50.0)),
              key=lambda x: abs(sol.policy(0, t, x, bounds=free)[0]))
    raw = sol.policy(0, t, far, bounds=free)[0]
    assert abs(raw) > 3.0 and sol.policy(0, t, far)[0] == np.clip(raw, -3.0, 3.0)
    so.save_solution(tmp_path / "s", sol)
    back = so.load(tmp_path / "s")
    np.testing.assert_array_equal(back.bounds[1], [3.0])
    assert back.policy(0, t, far)[0] == np.clip(raw, -3.0, 3.0)
    # sampled within a step on the plan's own trajectory, the interpolated reference gives
    # the plan's control; the held one feeds back the plan's motion (session 35)
    t_mid = t + 0.5 * float(sol.t[0][k + 1] - sol.t[0][k])
    x_mid = 0.5 * (sol.x[0][k] + sol.x[0][k + 1])
    np.testing.assert_allclose(sol.policy(0, t_mid, x_mid, reference="interpolate"),
                               sol.u[0][k], atol=1e-12)
    assert abs(sol.policy(0, t_mid, x_mid, bounds=free)[0] - sol.u[0][k][0]) > 1e-6
    with pytest.raises(ValueError, match="reference"):
        sol.policy(0, t, far, reference="linear")
    with pytest.raises(ValueError, match=r"bounds: expected a pair"):
        sol.policy(0, t, far, bounds=(1.0,))


def test_every_duration_fixed_and_no_parameter_free_is_refused_by_name():
    """Each update rule failed inside on its empty variables (a NumPy reduction error, an
    IndexError, an AttributeError), and the multistart blamed its starts (session 36)."""
    prob = _two_phases()
    for method in ("quasi-newton", "gradient", "joint"):
        with pytest.raises(ValueError, match="temporal.free: expected at least one True"):
            so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(
                method=method, free=[False, False]), progress=False)
    with pytest.raises(ValueError, match="temporal.free: expected at least one True"):
        so.solve_multistart(prob, 2, temporal=so.TemporalOptions(free=[False, False]))
    with pytest.raises(ValueError, match="temporal.duration_bounds: expected"):
        so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(
            duration_bounds=([0.1, 0.1, 0.1], [3.0, 3.0])), progress=False)


def test_rollout_and_total_cost_refuse_controls_of_another_grid():
    """9 steps in a 12-step phase rolled a shorter phase out, an extra control column was
    read as a control: each a wrong cost without an error."""
    prob = _di()
    data = prob.data()
    good = (jnp.zeros((12, 1)),)
    assert np.isfinite(float(so.total_cost(prob, data, good)))
    for us in ((jnp.zeros((9, 1)),), (jnp.zeros((12, 2)),), (jnp.zeros(12),),
               (jnp.zeros((12, 1)), jnp.zeros((12, 1)))):
        with pytest.raises(ValueError, match="us: expected one array per phase"):
            so.rollout(prob, data, us)
        with pytest.raises(ValueError, match="us: expected one array per phase"):
            so.total_cost(prob, data, us)


def test_the_joint_solve_names_the_durations_it_left_on_their_bounds():
    f = lambda x, u, p: jnp.array([x[1], u[0]])  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 14, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - 1) ** 2 + x[1] ** 2), 2, 1,
                            x0=np.zeros(2))       # no cost on time: longer is always cheaper
    sol = so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(method="joint"),
                                  progress=False)
    assert sol.durations[0] == pytest.approx(4.0)
    assert sol.info["durations_at_bound"] == [[0, "upper", pytest.approx(4.0)]]
    assert "phase 0 at its upper bound 4 s" in sol.message


def test_policy_bounds_and_integer_options_are_checked():
    prob = _di()
    sol = so.solve(prob)
    x = sol.x[0][0] + 10.0
    for bounds in ((np.zeros(2), np.ones(2)), (1.0, -1.0), (np.nan, 1.0)):
        with pytest.raises(ValueError, match="bounds: expected"):
            sol.policy(0, 0.3, x, bounds=bounds)
    assert sol.policy(0, 0.3, x, bounds=(-0.5, None))[0] >= -0.5
    assert sol.policy(0, 0.3, x, bounds=(None, 0.5))[0] <= 0.5      # was ignored whole
    for kw, name in (({"max_iter": 1.5}, "max_iter"), ({"max_iter": True}, "max_iter"),
                     ({"stall_iter": 2.5}, "stall_iter"), ({"c1": 2.0}, "c1")):
        with pytest.raises(ValueError, match=f"options.{name}"):
            so.solve(prob, options=so.ILQROptions(**kw))
    assert so.solve(prob, options=so.ILQROptions(max_iter=3.0)).iterations <= 3
    # the outer cap as well (2.5 ran three outer iterations where gradient_at_cap counted 2)
    for bad in (2.5, True, 0):
        with pytest.raises(ValueError, match="temporal.max_outer: expected an integer"):
            so.solve_spatiotemporal(prob, progress=False,
                                    temporal=so.TemporalOptions(max_outer=bad))


def _blows_up(x, u, p):
    return jnp.array([x[1], u[0] + 0.0 * jnp.sqrt(x[0] + 0.1)])    # NaN for x[0] < -0.1


def test_a_non_finite_cost_says_so_and_absent_terms_stay_zero():
    """A NaN weight: the message said the rollout was finite (it is: its cost is not). A
    rollout that blows up listed an infinite duration cost the problem does not have."""
    prob = _di()
    sol = so.solve(prob, params={"q": np.nan, "t": np.zeros(2)})
    assert sol.status == so.Status.NON_FINITE and np.isnan(sol.cost)
    assert "the cost of the last iterate is not finite" in sol.message
    bad = so.HybridProblem([so.Phase(_blows_up, lambda x, u, p: u @ u, 20, 1.0)], [],
                           lambda x, p: (x[0] - 1.0) ** 2, 2, 1, x0=np.zeros(2))
    sol = so.solve(bad, u_init=np.array([-3.0]))
    assert sol.status == so.Status.NON_FINITE
    assert sol.cost_terms["duration"] == 0.0 and sol.cost_terms["running"] == [np.inf]
