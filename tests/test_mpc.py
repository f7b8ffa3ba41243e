"""Receding-horizon controller (stiffopt.mpc): shifted warm start, budget, no recompilation,
and a run that succeeds where the time-indexed feedback law fails."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt.mpc import MPCController, MPCOptions, shift_plan, suffix_problem

from lq import random_params, switched_problem


# ---------------------------------------------------------------- a bounded double integrator
def di_dyn(x, u, p):
    return jnp.array([x[1], u[0]])


def di_run(x, u, p):
    return p["r"] * u[0] ** 2


def di_final(x, p):
    e = x - p["target"]
    return p["qf"] * (e @ e)


def di_time(d, p):
    return p["w"] * jnp.sum(d)


def double_integrator(N=25, T=2.0):
    """Reach x = 1 at rest with |u| <= 1, the final time free (cost w T); N = 25, a size
    no other test compiles (test_temporal counts the compilations of N = 30)."""
    return so.HybridProblem([so.Phase(di_dyn, di_run, N, T)], [], di_final, 2, 1,
                            x0=np.zeros(2), params={"r": 0.1, "qf": 1000.0, "w": 0.5,
                                                    "target": jnp.array([1.0, 0.0])},
                            u_min=-1.0, u_max=1.0, duration_cost=di_time)


def run_di(policy, end_of, x0, push_t, push_dv, dt=1e-3, t_max=6.0):
    """Exact zero-order-hold simulation of the double integrator at a ``dt`` sample rate,
    with a velocity kick at ``push_t``; the movement ends at ``end_of()`` (the plan's end)."""
    x, t, pushed = np.array(x0, float), 0.0, False
    while t < min(end_of(), t_max) - 1e-12:
        if not pushed and t >= push_t:
            x[1] += push_dv
            pushed = True
        u = float(np.asarray(policy(0, t, x))[0])
        h = min(dt, end_of() - t)
        x = np.array([x[0] + h * x[1] + 0.5 * h * h * u, x[1] + h * u])
        t += h
    return x


@pytest.fixture(scope="module")
def di_plan():
    prob = double_integrator()
    sol = so.solve_spatiotemporal(prob, np.zeros(1), temporal=so.TemporalOptions(tol=1e-6))
    assert sol.converged
    return prob, sol


@pytest.mark.parametrize("method,max_iter", [("quasi-newton", 30), ("joint", 15)])
def test_mpc_retimes_where_the_time_indexed_law_fails(di_plan, method, max_iter):
    prob, sol = di_plan
    T = sol.final_time
    kick = (0.6 * T, -0.8)    # a push backwards late in the movement: the bounded control
    x_fb = run_di(lambda j, t, x: np.clip(sol.policy(j, t, x), -1, 1), lambda: T,
                  np.zeros(2), *kick)
    ctrl = MPCController(prob, sol, MPCOptions(max_iter=max_iter, max_outer=10,
                                               replan_period=0.1, temporal_method=method))
    x_mpc = run_di(ctrl.policy, lambda: ctrl.phase_end(0), np.zeros(2), *kick)
    err_fb = np.abs(x_fb - [1.0, 0.0]).max()
    err_mpc = np.abs(x_mpc - [1.0, 0.0]).max()
    assert err_fb > 0.1                 # cannot come back in the planned time
    assert err_mpc < 0.02               # re-timed: the movement takes longer
    assert ctrl.phase_end(0) > T + 0.1
    assert len(ctrl.replans) >= 5


def test_shift_by_zero_reproduces_the_plan_and_by_dt_its_later_controls():
    rng = np.random.default_rng(3)
    prob = switched_problem(random_params(rng, 2, 1), rng.normal(size=2), N=(8, 6))
    sol = so.solve(prob)
    us, xs, Ls, d = shift_plan(sol, 0, 0.0, float(sol.durations[0]))
    for a, b in ((us, sol.u), (xs, sol.x), (Ls, sol.gains)):
        for j in range(2):
            np.testing.assert_array_equal(a[j], b[j])
    np.testing.assert_array_equal(d, sol.durations)
    dt = float(sol.durations[0] / 8)
    us, xs, Ls, d = shift_plan(sol, 0, dt, float(sol.durations[0]) - dt)
    np.testing.assert_array_equal(us[0][0], sol.u[0][1])
    np.testing.assert_allclose(xs[0][0], sol.x[0][1], atol=1e-14)
    np.testing.assert_allclose(xs[0][-1], sol.x[0][-1], atol=1e-14)
    # node k of the new grid lies in the old step floor((dt + k (tau - dt) / 8) / dt)
    k_old = np.floor((dt + np.arange(8) * (7 * dt / 8)) / dt + 1e-9).astype(int)
    np.testing.assert_array_equal(us[0], sol.u[0][k_old])
    np.testing.assert_array_equal(Ls[0], sol.gains[0][k_old])
    np.testing.assert_array_equal(us[1], sol.u[1])
    assert d[0] == pytest.approx(7 * dt) and d[1] == sol.durations[1]


def test_the_warm_start_is_the_cheaper_of_the_law_and_its_feedforward():
    """warm_start (both rollouts in one compiled call) against closed_loop_controls run
    twice: the law's controls and cost where it does better, the feedforward with the
    open-loop cost where the law does worse or diverges (NaN gains), never a zero."""
    from stiffopt.shortened import closed_loop_controls, warm_start, with_x0
    rng = np.random.default_rng(3)
    prob = switched_problem(random_params(rng, 2, 1), rng.normal(size=2), N=(8, 6))
    sol = so.solve(prob)
    moved = with_x0(prob, np.asarray(sol.x[0][0]) + 0.3)
    data = moved.data(durations=sol.durations)
    zeros = tuple(np.zeros_like(L) for L in sol.gains)
    u_open, J_open = closed_loop_controls(moved, data, sol.u, sol.x, zeros)
    for scale in (1.0, -40.0, np.nan):       # the law, a destabilizing one, a diverging one
        gains = tuple(scale * np.asarray(L) for L in sol.gains)
        u_cl, J_cl = closed_loop_controls(moved, data, sol.u, sol.x, gains)
        u, J = warm_start(moved, data, sol.u, sol.x, gains)
        if scale == 1.0:
            assert J_cl < J_open
            assert J == pytest.approx(J_cl, rel=1e-12)
            for a, b in zip(u, u_cl):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
        else:
            assert np.isnan(J_cl) or J_cl > J_open
            assert J == pytest.approx(J_open, rel=1e-12)
            for a, b in zip(u, sol.u):
                np.testing.assert_array_equal(a, b)


def test_a_budget_of_one_iteration_is_reported_and_its_best_iterate_used(di_plan):
    prob, sol = di_plan
    x = sol.x[0][10] + np.array([0.0, -0.5])
    t = float(sol.t[0][10])
    short = MPCController(prob, sol, MPCOptions(max_iter=1, max_outer=1))
    rec = short.replan(0, t, x)
    assert rec.budget_exhausted and rec.status == so.Status.MAX_ITERATIONS
    assert rec.cost < rec.warm_cost          # one iteration improved on the old law...
    full = MPCController(prob, sol, MPCOptions(max_iter=200, max_outer=40))
    best = full.replan(0, t, x)
    assert not best.budget_exhausted and best.status == so.Status.CONVERGED
    assert best.cost < rec.cost              # ...but did not converge
    # the cut-short plan is the one applied: its law at the re-plan instant
    u = short.policy(0, t, x)
    plan = short._active.sol
    np.testing.assert_allclose(u, np.clip(plan.u[0][0], -1, 1))
    assert "ended by the compute budget" in short.status


@pytest.mark.parametrize("method", ["quasi-newton", "joint"])
def test_replans_never_recompile_across_phases_and_cycles(method):
    rng = np.random.default_rng(5)
    prob = switched_problem(random_params(rng, 2, 1), rng.normal(size=2), N=(7, 5))
    sol = so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(max_outer=5))
    ctrl = MPCController(prob, sol, MPCOptions(max_iter=5, max_outer=2, replan_period=0.3,
                                               temporal_method=method), cyclic=True)
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)

    def cycle(x_push):
        for j in range(2):
            for t in np.linspace(0.0, 0.9 * sol.durations[j], 5):
                ctrl.policy(j, float(t), sol.x[j][0] + x_push)
    cycle(0.0)                       # the first cycle compiles each suffix once
    n_first = len(ctrl.replans)
    before = len(lowered)
    for k in range(3):               # later cycles: other states, other timings
        cycle(0.05 * (k + 1))
    assert len(ctrl.replans) >= n_first + 6
    assert {r.phase for r in ctrl.replans} == {0, 1} and ctrl.replans[-1].cycle == 3
    assert lowered[before:] == []


def test_the_sampled_law_follows_the_plan_between_its_nodes(di_plan):
    """Sampled faster than its grid, the law with a held reference feeds back the plan's
    own motion within a step; with the reference interpolated it is the plan's control on
    the plan's (linear) trajectory, and the node's law at the nodes."""
    from stiffopt.mpc import sampled_law
    prob, sol = di_plan
    dx = np.diff(np.asarray(sol.x[0]), axis=0)
    k = int(np.argmax([np.abs(L @ d).max() for L, d in zip(sol.gains[0], dx)]))  # a step the law acts on
    tk, tk1 = (float(sol.t[0][i] - sol.t[0][0]) for i in (k, k + 1))
    for i, t in ((k, tk), (k + 1, tk1)):
        x = sol.x[0][i] + np.array([0.03, -0.02])
        unclipped = (np.full(1, -np.inf), np.full(1, np.inf))     # sampled_law does not clip
        np.testing.assert_allclose(sampled_law(sol, 0, t, x),
                                   sol.policy(0, t, x, bounds=unclipped), atol=1e-12)
    t = tk + 0.3 * (tk1 - tk)
    x_mid = 0.7 * np.asarray(sol.x[0][k]) + 0.3 * np.asarray(sol.x[0][k + 1])
    np.testing.assert_allclose(sampled_law(sol, 0, t, x_mid), sol.u[0][k], atol=1e-12)
    held = sol.policy(0, t, x_mid)
    assert np.abs(held - sol.u[0][k]).max() > 1e-3      # the held reference pushes back
    ctrl = MPCController(prob, sol, MPCOptions(replan_at_events=False, reference="interpolate"))
    np.testing.assert_allclose(ctrl.policy(0, t, x_mid), np.clip(sol.u[0][k], -1, 1))
    with pytest.raises(ValueError, match="reference"):
        MPCController(prob, sol, MPCOptions(reference="spline"))
    with pytest.raises(ValueError, match="temporal_method"):
        MPCController(prob, sol, MPCOptions(temporal_method="newton"))


def test_a_lead_plans_from_the_predicted_state_and_applies_the_plan_there(di_plan):
    prob, sol = di_plan
    T = float(sol.durations[0])
    ctrl = MPCController(prob, sol, MPCOptions(max_iter=3, max_outer=1, lead=0.2,
                                               replan_before=((0, 0.6 * T),), apply_delay=True))
    ctrl.warmup()                                 # compiled: a re-plan takes well under 0.2 s
    ts = np.arange(0.0, 0.7 * T, 0.01)
    tj = sol.t[0] - sol.t[0][0]
    plan_x = lambda t: np.array([np.interp(t, tj, sol.x[0][:, i]) for i in range(2)])  # noqa
    for t in ts:                                  # on the plan: the predicted state is its own
        ctrl.policy(0, float(t), plan_x(t))
    assert len(ctrl.replans) == 1                 # once, when 0.6 T were left
    rec, pl = ctrl.replans[0], ctrl._active
    assert rec.lead == 0.2 and 0.4 * T <= rec.t_in_phase <= 0.4 * T + 0.01
    assert pl.record is rec and pl.t0 == pytest.approx(rec.t_in_phase + 0.2)
    assert rec.applied_at >= rec.clock + 0.2 - 1e-9
    # the plan's own state 0.2 s on, up to the held controls resampled on the shifted grid
    # (steps of 80 ms: a switch moves by less than a step, |u| <= 1)
    np.testing.assert_allclose(pl.sol.x[0][0], plan_x(pl.t0), atol=0.02)
    assert np.abs(pl.sol.x[0][0] - plan_x(rec.t_in_phase)).max() > 0.05   # not the state now
    # the lead never crosses the planned end of the phase: then the plan starts now
    late = MPCController(prob, sol, MPCOptions(max_iter=1, max_outer=1, lead=0.35 * T))
    assert late.replan(0, 0.6 * T, plan_x(0.6 * T)).lead == 0.0      # 0.05 T < the floor
    with pytest.raises(ValueError, match="replan_before"):
        MPCController(prob, sol, MPCOptions(replan_before=((1, 0.1),)))
    with pytest.raises(ValueError, match="floor"):      # 0.1 of the phase: stretched
        MPCController(prob, sol, MPCOptions(replan_before=((0, 0.05 * T),)))
    with pytest.raises(ValueError, match="lead"):
        MPCController(prob, sol, MPCOptions(lead=-0.1))


def test_a_replan_on_its_own_step_count_is_compiled_at_warmup_only(di_plan):
    prob, sol = di_plan
    T = float(sol.durations[0])
    ctrl = MPCController(prob, sol, MPCOptions(max_iter=3, max_outer=1,
                                               replan_before=((0, 0.5 * T, 9),)))
    ctrl.warmup()
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    for push in (0.0, 0.05, -0.05):
        ctrl.reset()
        for t in np.linspace(0.0, 0.8 * T, 41):
            k = min(int(t / T * 25), 24)
            ctrl.policy(0, float(t), sol.x[0][k] + push)
        assert ctrl._active.sol.u[0].shape[0] == 9       # the rest of the phase on 9 steps
        assert ctrl._active.sol.durations[0] == pytest.approx(0.5 * T, rel=0.1)
    assert len(ctrl.replans) == 3 and lowered == []


def test_a_replan_before_entry_is_solved_with_its_own_budget(di_plan):
    """``(phase, s, steps, max_iter, max_outer)``: the early re-plan gets its budget, the
    event re-plans keep theirs; a pushed state needs more than one iteration."""
    prob, sol = di_plan
    T = float(sol.durations[0])
    tj = sol.t[0] - sol.t[0][0]

    def run(entry):
        ctrl = MPCController(prob, sol, MPCOptions(max_iter=1, max_outer=1,
                                                   replan_before=(entry,)))
        for t in np.arange(0.0, 0.6 * T, 0.01):
            x = np.array([np.interp(t, tj, sol.x[0][:, i]) for i in range(2)])
            ctrl.policy(0, float(t), x + np.array([0.2, -0.1]))
        assert len(ctrl.replans) == 1
        return ctrl.replans[0]

    short, own = run((0, 0.5 * T)), run((0, 0.5 * T, None, 50, 30))
    assert short.budget_exhausted and not own.budget_exhausted
    assert own.status == so.Status.CONVERGED and own.cost < short.cost
    with pytest.raises(ValueError, match="max_iter"):
        MPCController(prob, sol, MPCOptions(replan_before=((0, 0.5 * T, None, 0),)))


def test_a_polled_solve_is_the_same_solve_and_a_stop_keeps_its_best_iterate():
    """``solve_spatiotemporal(should_stop=...)``: polled but never stopped, the chunked inner
    solves give the unpolled result to the last bit; stopped at the k-th poll, the result is
    ``INTERRUPTED`` with fewer iterations, a cost between the optimum and the first inner
    solve's start, finite feedback gains, and (stopped within the first inner solve) no
    gradient (NaN, not computed)."""
    prob = double_integrator()
    t = so.TemporalOptions(tol=1e-6)
    full = so.solve_spatiotemporal(prob, np.zeros(1), temporal=t)
    polls = []
    same = so.solve_spatiotemporal(prob, np.zeros(1), temporal=t,
                                   should_stop=lambda: polls.append(1) or False)
    assert full.converged and len(polls) > full.info["outer_iterations"]
    assert same.cost == full.cost and same.iterations == full.iterations
    np.testing.assert_array_equal(same.durations, full.durations)
    start_cost = so.solve(prob, np.zeros(1), options=so.ILQROptions(max_iter=1)).history[0]["cost"]
    costs = []
    for k in (1, 10):
        polls.clear()
        cut = so.solve_spatiotemporal(prob, np.zeros(1), temporal=t,
                                      should_stop=lambda: polls.append(1) or len(polls) > k)
        assert cut.status == so.Status.INTERRUPTED and len(polls) == k + 1
        assert cut.iterations < full.iterations
        assert full.cost < cut.cost < start_cost
        assert all(np.isfinite(g).all() for g in cut.gains)
        costs.append(cut.cost)
    assert costs[1] < costs[0]          # stopped later: a better iterate
    polls.clear()
    first = so.solve_spatiotemporal(prob, np.zeros(1), temporal=t,
                                    should_stop=lambda: polls.append(1) or len(polls) > 1)
    assert first.iterations == so.temporal.inner.INTERRUPT_CHUNK
    assert np.isnan(first.info["gradient"]).all() and first.info["outer_iterations"] == 0
    with pytest.raises(ValueError, match="should_stop"):
        so.solve_spatiotemporal(prob, np.zeros(1), should_stop=1.0)


def _drive_along_plan(ctrl, sol):
    """The controller's policy along the plan's own states of phase 0, sampled every 1 ms
    up to 0.97 of the phase."""
    tj = sol.t[0] - sol.t[0][0]
    for t in np.arange(0.0, 0.97 * float(sol.durations[0]), 1e-3):
        ctrl.policy(0, float(t), np.array([np.interp(t, tj, sol.x[0][:, i]) for i in range(2)]))


def _ticking_inner_iterations(monkeypatch, clock, seconds, record=None):
    """Make every inner iteration of a polled solve advance ``clock[0]`` by ``seconds``
    (``record``: a list that gets each chunk's iteration count)."""
    from stiffopt.temporal import inner
    resume = inner._inner_resume

    def ticking(problem, variables, v, data, state, opts):
        out = resume(problem, variables, v, data, state, opts)
        ran = int(out.iteration) - int(state.iteration)
        if record is not None:
            record.append(ran)
        clock[0] += seconds * ran
        return out
    monkeypatch.setattr(inner, "_inner_resume", ticking)


def test_a_deadline_sizes_the_chunks_to_the_time_left_and_stops_before_crossing_it(
        monkeypatch):
    """A :class:`~stiffopt.temporal.inner.Deadline` (the MPC's time limit): on a clock that
    advances one second per inner iteration, a limit at 10.5 s ends the temporal solve
    after exactly 10 iterations: the first chunk (one iteration) measures the time per
    iteration, the later chunks take as many as fit, and the iteration that would cross
    the limit is not started. A plain ``should_stop`` on the same clock polls every
    ``INTERRUPT_CHUNK`` iterations and never stops sooner. Far from its limit, the chunked
    solve is the unpolled one to the last bit."""
    from stiffopt.temporal import inner
    prob = double_integrator()
    t = so.TemporalOptions(tol=1e-6)
    full = so.solve_spatiotemporal(prob, np.zeros(1), temporal=t)
    clock, chunks = [0.0], []
    _ticking_inner_iterations(monkeypatch, clock, 1.0, chunks)
    far = so.solve_spatiotemporal(prob, np.zeros(1), temporal=t,
                                  should_stop=inner.Deadline(lambda: clock[0], 1e9))
    assert far.cost == full.cost and far.iterations == full.iterations
    np.testing.assert_array_equal(far.durations, full.durations)
    assert chunks[0] == 1 and max(chunks) <= inner.INTERRUPT_CHUNK < full.iterations
    ran = {}
    for name, stop in (("deadline", inner.Deadline(lambda: clock[0], 10.5)),
                       ("plain", lambda: clock[0] > 10.5)):
        clock[0], chunks[:] = 0.0, []
        cut = so.solve_spatiotemporal(prob, np.zeros(1), temporal=t, should_stop=stop)
        assert cut.status == so.Status.INTERRUPTED
        ran[name] = sum(chunks)
    assert ran["deadline"] == 10 and ran["plain"] >= 11


def test_a_lead_budget_ends_a_replan_within_its_lead_and_warmup_compiles_the_polled_path(
        di_plan, monkeypatch):
    """``lead_budget``: a re-plan that plans ``lead`` seconds ahead stops once its compute
    reaches that fraction of the lead (here 1 ms of lead: at its first poll), with the
    best iterate so far and the record saying so; the warm-up ran without a limit and
    compiled every piece, so the timed re-plans compile nothing."""
    prob, sol = di_plan
    x = sol.x[0][10] + np.array([0.0, -0.5])
    t = float(sol.t[0][10])
    opts = MPCOptions(max_iter=200, max_outer=40, lead=1e-3, lead_budget=0.5,
                      apply_delay=True, delay_clock="cpu")
    ctrl = MPCController(prob, sol, opts)
    ctrl.warmup()
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    rec = ctrl.replan(0, t, x)
    assert rec.timed_out and rec.budget_exhausted and rec.status == so.Status.INTERRUPTED
    assert rec.cost <= rec.warm_cost
    free = MPCController(prob, sol, opts._replace(lead_budget=None)).replan(0, t, x)
    assert not free.timed_out and free.status == so.Status.CONVERGED and free.cost < rec.cost
    assert lowered == []
    # on a simulated CPU clock (0.1 s per inner iteration, 0.3 s per outer derivative
    # evaluation) the limit fires at known points: in the first inner solve, before or in
    # an outer step, in the final re-solve; none of the stops compiles anything (a compile
    # there would count in the very time being limited)
    import time as real_time
    import types
    from stiffopt.temporal import loop
    clock = [0.0]
    derivs = loop.jit_outer_derivatives

    def derivs_ticking(*a, **k):
        clock[0] += 0.3
        return derivs(*a, **k)
    _ticking_inner_iterations(monkeypatch, clock, 0.1)
    monkeypatch.setattr(loop, "jit_outer_derivatives", derivs_ticking)
    monkeypatch.setattr("stiffopt.mpc.time", types.SimpleNamespace(
        perf_counter=real_time.perf_counter, process_time=lambda: clock[0]))
    costs, iterations, measured = [], [], {}
    for fraction in (1.0, 0.2, 0.4, 0.6, 0.8):   # limits of 0.9 (measures), 0.18 ... 0.72 s
        c2 = MPCController(prob, sol, opts._replace(lead=0.9, lead_budget=fraction))
        c2._suffix = ctrl._suffix       # the warmed-up suffix problems (same compiled code)
        c2._deadline_costs = measured   # the derivative times measured by the first
        r = c2.replan(0, t, x)
        assert r.timed_out and r.status == so.Status.INTERRUPTED and r.cost <= r.warm_cost
        if fraction == 1.0:
            assert set(next(iter(measured.values()))) == {"start", "step"}
            continue
        # stopped before crossing the limit: no inner iteration (0.1 s, measured by the
        # solve's first) or outer derivative evaluation (0.3 s) begun that did not fit
        assert r.cpu_s <= fraction * 0.9 + 1e-9
        costs.append(r.cost)
        iterations.append(c2._pending[-1].sol.iterations)
    assert lowered == []
    # a longer limit: more iterations, a plan never worse (the best iterate is kept)
    assert iterations == sorted(iterations) and iterations[0] < iterations[-1]
    assert all(b <= a for a, b in zip(costs, costs[1:])) and costs[-1] < costs[0]
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="lead_budget"):
            MPCController(prob, sol, opts._replace(lead_budget=bad))


def test_suffix_problems_compare_equal_and_charge_the_whole_duration_cost(di_plan):
    prob, _ = di_plan
    a, b = suffix_problem(prob, 0), suffix_problem(prob.replace(x0=np.ones(2)), 0)
    assert a == b and hash(a) == hash(b)
    d = a.data(durations=[1.2], params=(prob.params, jnp.array([0.5])))
    # w * (elapsed 0.5 + remaining 1.2)
    assert float(a.duration_cost(d.durations, d.params)) == pytest.approx(0.5 * 1.7)
    with pytest.raises(ValueError, match="options"):
        MPCController(prob, _, options={"max_iter": 3})


@pytest.mark.slow
def test_quick_robustness_study_writes_the_interface_keys(tmp_path):
    import json

    from stiffopt.report import reproduce
    reproduce("robustness", tmp_path, quick=True, echo=lambda *a: None)
    r = json.loads((tmp_path / "results.json").read_text())
    m = r["multiswing"]
    for k in ("open_loop", "feedback", "mpc", "mpc_delayed"):
        assert len(m[k]) == len(m["mismatch"]) and all(0 <= v <= 1 for v in m[k])
    for k in ("pushes_total", "pushes_recovered_feedback", "pushes_recovered_mpc",
              "hops_uneven_feedback", "hops_uneven_mpc"):
        assert isinstance(r["hopping"][k], int)
    assert r["replan_ms"]["median"] > 0 and r["replan_ms"]["max"] >= r["replan_ms"]["p95"]
    assert len(m["feedback_event"]) == len(m["mismatch"])
    s = r["single_swing"]
    assert all(0 <= s[k] <= 1 for k in ("open_loop", "feedback", "feedback_event", "mpc"))
    for f in ("report.md", "multiswing_success.png", "hopping_robustness.png",
              "single_swing_success.png", "replan_times.png"):
        assert (tmp_path / f).stat().st_size > 0


def test_the_hopping_figure_draws_a_part_with_only_a_push_map_or_only_terrains():
    """A part of the study (benchmarks/robustness_parts.py) may hold the push map or the
    uneven-ground runs alone: the figure then has only those panels, and with neither it
    says so instead of drawing an empty map (matplotlib's 'Invalid shape (0,)')."""
    from stiffopt.robustness_plots import hopping_figure
    runs = {"feedback_2cm_s1": {"hops": 1000, "fell": False},
            "mpc_2cm_s1": {"hops": 640, "fell": True}}
    ground = {"map_feedback": [], "map_mpc": [], "magnitudes_N": [], "phases": [0.0, 0.5],
              "uneven": runs, "hops_target": 1000}
    pushes = {**ground, "uneven": {}, "magnitudes_N": [-100.0, 100.0],
              "map_feedback": [[True, False], [True, True]],
              "map_mpc": [[True, True], [True, True]]}
    assert len(hopping_figure(ground).axes) == 1
    assert len(hopping_figure(pushes).axes) == 2
    assert len(hopping_figure({**pushes, "uneven": runs}).axes) == 3
    with pytest.raises(ValueError, match="neither a push map nor uneven-ground runs"):
        hopping_figure({**ground, "uneven": {}})


def test_the_report_of_a_terrain_only_part_has_no_push_row():
    """The report rows of a hopping part without the push map (the committed
    docs/robustness/hopping_u2s12 parts) give its terrains and no 'pushes recovered ... of 0'
    row; with the map the row is there."""
    import json
    from pathlib import Path

    from stiffopt.report_rows import rows_robustness
    part = Path(__file__).parent.parent / "docs/robustness/hopping_u2s12"
    res = json.loads((part / "results.json").read_text())
    names = [r[0] for r in rows_robustness(res)]
    assert not any(n.startswith("hopping pushes recovered") for n in names), names
    assert any(n.startswith("hops before a fall, +-2 cm ground") for n in names), names
    h = {**res["hopping"], "pushes_total": 40, "pushes_recovered_feedback": 20,
         "pushes_recovered_mpc": 40, "pushes_recovered_mpc_delayed": 39}
    row = [r for r in rows_robustness({**res, "hopping": h})
           if r[0].startswith("hopping pushes recovered")]
    assert row and row[0][2] == "20 / 40 / 39 of 40", row


def test_studies_kept_from_an_earlier_results_json_are_marked_as_such():
    """``robustness.keep`` fills the studies a run lacks from an earlier results.json
    unchanged, records where they came from, refuses when there is nothing to keep, and
    the report's re-plan rows say which times were pooled from the studies run and which
    study was kept."""
    import json
    from pathlib import Path

    from stiffopt.experiments.robustness import keep
    from stiffopt.report_rows import rows_robustness
    old = json.loads((Path(__file__).parent.parent / "docs/robustness/results.json").read_text())
    res = {k: v for k, v in old.items() if k not in ("hopping", "single_swing", "kept_from")
           and not k.startswith(("mpc_options_hopping", "mpc_options_single"))}
    out = keep(res, old, "earlier/results.json")
    assert out["kept_from"]["studies"] == ["hopping", "single_swing"]
    assert out["kept_from"]["source"] == "earlier/results.json"
    assert out["hopping"] == old["hopping"] and out["single_swing"] == old["single_swing"]
    assert out["mpc_options_hopping_delayed"] == old["mpc_options_hopping_delayed"]
    assert out["multiswing"] is res["multiswing"] and "kept_from" not in res
    with pytest.raises(ValueError, match="holds none of the studies missing here"):
        keep(out, old, "earlier/results.json")
    by = {k: out[k]["replan_ms"] for k in ("multiswing", "hopping", "single_swing")}
    notes = {r[0]: r[3] for r in rows_robustness({**out, "replan_ms_by_study": by})}
    assert notes["re-plan time, all [ms]: median / p95 / max"].endswith(
        "pooled over the studies run here (multiswing)")
    assert notes["re-plan time, hopping [ms]: median / p95 / max"].endswith("not re-run")
    assert "kept" not in notes["re-plan time, multiswing [ms]: median / p95 / max"]


def _robustness_parts():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).parent.parent / "benchmarks/robustness_parts.py"
    spec = importlib.util.spec_from_file_location("robustness_parts", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _ms_part(levels, first, successes, batched=0.5,
             keys=("feedback_event", "mpc", "mpc_delayed")):
    """A multi-swing part (the fields merge_multiswing reads): per level, its robots'
    successes from robot ``first`` on, for the controllers ``keys``."""
    runs = {k: [[{"success": bool(x), "grasped": 3 * x, "errors_mm": []} for x in ok]
                for ok in successes] for k in keys}
    m = {"mismatch": list(levels), "event_runs": runs, "mpc_first": first, "nominal": {},
         **{k: [batched] * len(levels) for k in ("open_loop", "feedback", "feedback_time_based")},
         **{k: [float(np.mean(ok)) for ok in successes] for k in runs}}
    return {"multiswing": m, "_replans": [], "wall_s": 1.0}


def test_parts_of_one_mismatch_level_are_joined_in_robot_order():
    """Robots 0-2 and 3-4 of +-1 % in two parts and +-2 % in a third merge into one level
    of five robots each (rate 3 of 5, not the mean of the parts' rates); a gap in the
    robots or batched rates that differ (other robots drawn) are refused."""
    merge = _robustness_parts().merge_multiswing
    a = _ms_part([0.01], 0, [[1, 1, 0]])
    b = _ms_part([0.01], 3, [[0, 1]])
    c = _ms_part([0.02], 0, [[1, 0, 0, 0, 0]])
    m = merge([b, c, a])["multiswing"]
    assert m["mismatch"] == [0.01, 0.02]
    assert m["mpc"] == [0.6, 0.2] and m["mpc_delayed"] == [0.6, 0.2]
    assert [r["success"] for r in m["event_runs"]["mpc"][0]] == [True, True, False, False, True]
    assert m["mpc_samples"] == "5/5" and m["open_loop"] == [0.5, 0.5]
    with pytest.raises(ValueError, match="not one range from 0"):
        merge([a, _ms_part([0.01], 4, [[1]])])
    # robots 3-4 of the delayed MPC alone: the others keep robots 0-2
    d = merge([a, _ms_part([0.01], 3, [[1, 1]], keys=("mpc_delayed",))])["multiswing"]
    assert d["mpc_delayed"] == [0.8] and d["mpc"] == [2 / 3]
    assert d["event_samples"] == {"feedback_event": [3], "mpc": [3], "mpc_delayed": [5]}
    assert d["mpc_samples"] == "feedback event 3, mpc 3, mpc delayed 5"
    with pytest.raises(ValueError, match="not the same robots"):
        merge([a, _ms_part([0.01], 3, [[1]], batched=0.4)])
    from stiffopt.experiments.robustness_brachiation import multiswing_study
    with pytest.raises(ValueError, match=r"robots 2 \.\.\. 4, expected within the 4 drawn"):
        multiswing_study(None, None, None, samples=4, mpc_samples=3, mpc_first=2)
    with pytest.raises(ValueError, match="expected some of"):
        multiswing_study(None, None, None, samples=4, controllers=("mpc", "law"))


def lq_time(d, p):
    return 1.0 * jnp.sum(d) ** 2       # nonlinear in the total: the elapsed offsets matter


def test_a_replan_from_the_plans_own_state_reproduces_its_remainder():
    """At the start of phase 1, from the plan's own state, the shortened problem (suffix 1:
    its running cost, the terminal cost and the duration cost on the whole movement's
    durations) has the plan's remainder as its optimum: the re-plan returns it."""
    rng = np.random.default_rng(11)
    prob = switched_problem(random_params(rng, 2, 1), rng.normal(size=2), N=(9, 7))
    prob = prob.replace(duration_cost=lq_time)
    sol = so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(tol=1e-9, max_outer=200))
    assert sol.converged
    ctrl = MPCController(prob, sol, MPCOptions(max_iter=100, max_outer=50))
    rec = ctrl.replan(1, 0.0, sol.x[1][0])
    new = ctrl._pending[-1].sol
    ct = sol.cost_terms
    remainder = ct["terminal"] + ct["running"][1] + ct["duration"]
    assert rec.warm_cost == pytest.approx(remainder, rel=1e-9)
    assert rec.cost == pytest.approx(remainder, rel=1e-5)   # both optima to solver tol
    np.testing.assert_allclose(new.durations, sol.durations[1:], rtol=1e-3)  # flat in d
    np.testing.assert_allclose(new.u[0], sol.u[1], atol=1e-3 * np.abs(sol.u[1]).max())
    np.testing.assert_allclose(new.gains[0], sol.gains[1], atol=1e-2 * np.abs(sol.gains[1]).max())
    # a wrong elapsed time (the duration cost charged on the suffix alone) moves the optimum
    ctrl._durations_seen = [0.0]
    ctrl.replan(1, 0.0, sol.x[1][0])
    assert abs(ctrl._pending[-1].sol.durations[0] / sol.durations[1] - 1) > 1e-2


def test_a_periodic_replan_close_to_the_planned_event_is_skipped_unless_late(di_plan):
    prob, sol = di_plan
    T = float(sol.durations[0])
    ctrl = MPCController(prob, sol, MPCOptions(max_iter=2, max_outer=1, replan_period=0.05,
                                               min_remaining=0.1))
    x = sol.x[0][0]
    for t in (0.0, 0.5 * T, 0.95 * T):        # 0.05 T left: below the 0.1 T floor
        ctrl.policy(0, t, x)
    assert [round(r.t_in_phase / T, 2) for r in ctrl.replans] == [0.5]
    ctrl.policy(0, 1.05 * T, x)               # late: re-timed with the floor's horizon
    assert len(ctrl.replans) == 2
    assert ctrl.phase_end(0) == pytest.approx(1.05 * T + 0.1 * T, rel=0.06)


def test_a_two_cycle_horizon_plans_into_the_next_cycle_and_its_law_runs_there():
    """horizon_cycles = 2 (hopping, issue 16): a re-plan in the last phase solves it plus
    the whole next cycle (the wrap transition between them); the next cycle starts with
    that plan's second part, not the periodic plan; no recompilation in later cycles. The
    one-cycle controller starts the next cycle with the periodic plan."""
    from lq import psi, reset
    from stiffopt.mpc import repeated_problem
    rng = np.random.default_rng(5)
    prob = switched_problem(random_params(rng, 2, 1), rng.normal(size=2), N=(7, 5))
    sol = so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(max_outer=5))
    wrap = so.Transition(reset, psi)
    two = repeated_problem(prob, wrap, 2)
    assert two.num_phases == 4 and two.transitions[1] == wrap
    # the two-cycle cost of the periodic controls twice, from x0: the plan's own cycle
    # (without its terminal cost), the wrap's via cost at its end, the cycle from there
    d = two.data(durations=np.tile(sol.durations, 2))
    J2 = float(so.total_cost(two, d, tuple(sol.u) * 2))
    x_mid = sol.x[1][-1]
    second = float(so.total_cost(prob, prob.data(durations=sol.durations,
                                                 x0=reset(x_mid, prob.params)), tuple(sol.u)))
    first = sol.cost - sol.cost_terms["terminal"]
    assert J2 == pytest.approx(first + float(psi(x_mid, prob.params)) + second, rel=1e-9)
    with pytest.raises(ValueError, match="horizon_cycles"):
        MPCController(prob, sol, horizon_cycles=2, wrap=wrap)       # not cyclic
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    opts = MPCOptions(max_iter=5, max_outer=2, replan_at_events=(1,))
    laws = {}
    for cycles in (1, 2):
        c = MPCController(prob, sol, opts, cyclic=True, horizon_cycles=cycles,
                          wrap=wrap if cycles > 1 else None)
        x1 = sol.x[1][0] + 0.3
        c.policy(0, 0.0, sol.x[0][0])
        c.policy(1, 0.0, x1)                         # re-plans phases 1 (+ 0, 1 next cycle)
        plan = c._active.sol
        assert len(plan.u) == 1 + 2 * (cycles - 1)
        x = sol.x[0][0] + 0.1
        laws[cycles] = (c.policy(0, 0.0, x), plan, x)    # the next cycle starts
        before = len(lowered)
        for k in range(3):
            c.policy(1, 0.0, x1 + 0.05 * k)
            c.policy(0, 0.0, x)
        assert lowered[before:] == [] and c.replans[-1].cycle == 3
    u2, plan2, x = laws[2]
    np.testing.assert_allclose(u2, np.clip(plan2.policy(1, 0.0, x), *prob.bounds()))
    np.testing.assert_allclose(laws[1][0], np.clip(sol.policy(0, 0.0, x), *prob.bounds()))
    assert np.abs(u2 - laws[1][0]).max() > 1e-6



def test_a_coarse_tail_plans_the_next_cycle_on_fewer_steps_and_resamples_it_when_it_comes():
    """tail_steps (issue 16, a cheaper two-cycle re-plan): the cycle after the current one
    is planned on the given step counts; when that cycle comes, its re-plan starts from the
    tail re-sampled onto the problem's grid; the problem's own counts as the tail change
    nothing; no recompilation in later cycles; bad counts are rejected."""
    from lq import psi, reset
    from stiffopt.mpc import repeated_problem
    from stiffopt.shortened import regrid
    rng = np.random.default_rng(5)
    prob = switched_problem(random_params(rng, 2, 1), rng.normal(size=2), N=(7, 5))
    sol = so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(max_outer=5))
    wrap = so.Transition(reset, psi)
    two = repeated_problem(prob, wrap, 2, tail_steps=(3, 2))
    assert [ph.num_steps for ph in two.phases] == [7, 5, 3, 2]
    for bad in ((3,), (3, 0), (3, 2.0), (3, True), 5):
        with pytest.raises(ValueError, match="tail_steps"):
            repeated_problem(prob, wrap, 2, tail_steps=bad)
    with pytest.raises(ValueError, match="tail_steps"):
        MPCController(prob, sol, cyclic=True, tail_steps=(3, 2))     # one cycle
    # regrid: controls and gains held, states linear; the same arrays on the same grid
    u, x, L = np.arange(4.0)[:, None], np.linspace(0, 4, 5)[:, None] * [1.0, -2.0], \
        np.arange(4.0)[:, None, None] * np.ones((4, 1, 2))
    u8, x8, L8 = regrid(u, x, L, 8)
    np.testing.assert_array_equal(u8[:, 0], np.repeat(np.arange(4.0), 2))
    np.testing.assert_allclose(x8, np.linspace(0, 4, 9)[:, None] * [1.0, -2.0])
    np.testing.assert_array_equal(L8[:, 0, 0], np.repeat(np.arange(4.0), 2))
    assert all(a is b for a, b in zip(regrid(u, x, L, 4), (u, x, L)))
    np.testing.assert_array_equal(regrid(u, x, L, 2)[0][:, 0], [0.0, 2.0])
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    opts = MPCOptions(max_iter=5, max_outer=2, replan_at_events=True)
    costs = {}
    for tail in (None, (7, 5), (3, 2)):
        c = MPCController(prob, sol, opts, cyclic=True, horizon_cycles=2, wrap=wrap,
                          tail_steps=tail)
        x1 = sol.x[1][0] + 0.3
        c.policy(0, 0.0, sol.x[0][0])
        c.policy(1, 0.0, x1)                     # re-plans phase 1 + the next cycle's tail
        assert [u.shape[0] for u in c._active.sol.u] == [5] + list(tail or (7, 5))
        x = sol.x[0][0] + 0.1
        c.policy(0, 0.0, x)                      # the next cycle: its tail is re-sampled
        assert [u.shape[0] for u in c._active.sol.u] == [7, 5] + list(tail or (7, 5))
        before = len(lowered)
        for k in range(3):
            c.policy(1, 0.0, x1 + 0.05 * k)
            c.policy(0, 0.0, x)
        assert lowered[before:] == [] and c.replans[-1].cycle == 4
        costs[tail] = [r.cost for r in c.replans]
    assert costs[(7, 5)] == costs[None]
    assert costs[(3, 2)] != costs[None] and np.all(np.isfinite(costs[(3, 2)]))


def test_a_coarse_lookahead_plans_the_later_phases_on_fewer_steps_and_resamples_them_when_they_come():
    """lookahead_steps (issue 16, a cheaper multi-swing re-plan): a re-plan in phase 0 plans
    phase 1 on the given count; at phase 1's event its re-plan starts on the problem's grid,
    warm-started with the look-ahead re-sampled; the problem's own counts (or None
    entries) change nothing; no recompilation in later runs; bad counts are rejected."""
    from stiffopt.shortened import regrid
    rng = np.random.default_rng(6)
    prob = switched_problem(random_params(rng, 2, 1), rng.normal(size=2), N=(7, 6))
    sol = so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(max_outer=5))
    assert [ph.num_steps for ph in suffix_problem(prob, 0, 4, (None, 3)).phases] == [4, 3]
    assert [ph.num_steps for ph in suffix_problem(prob, 1, None, (2, 3)).phases] == [6]
    for bad in ((3,), (None, 0), (None, 2.0), (None, True), 5):
        with pytest.raises(ValueError, match="lookahead_steps"):
            MPCController(prob, sol, lookahead_steps=bad)
    with pytest.raises(ValueError, match="lookahead_steps"):
        MPCController(prob, sol, cyclic=True, horizon_cycles=2, wrap=so.Transition(
            lambda x, p: x), lookahead_steps=(None, 3))
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    opts = MPCOptions(max_iter=5, max_outer=2, replan_at_events=True, replan_period=0.3)
    costs = {}
    for look in (None, (None, 6), (7, 6), (None, 3)):
        c = MPCController(prob, sol, opts, lookahead_steps=look)
        for run in range(2):
            c.reset()
            n0 = len(c.replans)
            x = sol.x[0][0] + 0.05 * run
            c.policy(0, 0.0, x)
            c.policy(0, 0.31, sol.x[0][2])           # a periodic re-plan in phase 0
            ahead = 3 if look == (None, 3) else 6
            assert [u.shape[0] for u in c._active.sol.u] == [7, ahead]
            ahead_plan = c._active.sol
            x1 = sol.x[1][0] + 0.1
            _, _, (us, xs, Ls), _, _ = c._warm(1, 0.0, x1)     # phase 1's warm start
            np.testing.assert_array_equal(us[0], regrid(ahead_plan.u[1], ahead_plan.x[1],
                                                        ahead_plan.gains[1], 6)[0])
            c.policy(1, 0.0, x1)                     # its event: re-planned on its own grid
            assert [u.shape[0] for u in c._active.sol.u] == [6]
            assert all(np.isfinite(r.cost) for r in c.replans[n0:])
            if run == 0:
                before = len(lowered)
        assert lowered[before:] == []                # the second run compiled nothing
        costs[look] = [r.cost for r in c.replans]
    assert costs[(None, 6)] == costs[None] and costs[(7, 6)] == costs[None]
    assert costs[(None, 3)] != costs[None]


@pytest.mark.slow
def test_the_two_cycle_hopping_mpc_recovers_a_push_the_time_indexed_law_falls_after():
    """The hopping study's -400 N push at 75 % of the cycle (6 s run): the time-indexed law
    falls, the MPC re-planning at touch-down and lift-off two cycles ahead hops on."""
    from stiffopt.experiments import robustness_hopping as RH
    from stiffopt.problems import hopping as H
    prob, sol, gait = RH.hopping_plan()
    push = ((1.0 + 0.75 * sol.final_time, 0.05, -400.0),)
    _, fell_fb = RH.hop_run(H.policy_of(sol), gait["x0"], 6.0, pushes=push)
    ctrl = RH.controller(prob, sol, MPCOptions(max_iter=5, max_outer=1, solver=H.SOLVER_OPTIONS),
                          cyclic=True, cycles=2)
    hops, fell = RH.hop_run(ctrl.policy, gait["x0"], 6.0, pushes=push)
    assert fell_fb and not fell and hops >= 10
    assert {r.phase for r in ctrl.replans} == {0, 1}


@pytest.mark.slow
def test_the_multiswing_mpc_catches_the_bars_the_time_indexed_law_misses_on_a_mismatched_robot():
    """The study's multi-swing plan (dt = 10 ms) on the continuous robot, grasps by the state,
    robot 4 of the study's 8 at +-1 % parameter mismatch: the time-indexed law misses bar 1
    (by 13.4 mm with session 9's plan, 10.3 mm with session 12's, J 39.802); the study's
    MPC (re-plans at the grasps and on the plan's grid in the swing-up's last 1.2 s and
    within the swings, :func:`~stiffopt.experiments.robustness.multiswing_options`)
    catches all three within 1 cm (3.1 / 1.6 / 5.9 mm in session 12's study part). (With the plan of session 9, T1 = 5.809 s, the law catches all three
    at the nominal parameters, as the MPC does; with session 8's it missed bar 3 there.)"""
    from stiffopt.experiments import robustness as R
    from stiffopt.experiments import robustness_brachiation as B
    from stiffopt.experiments.robustness_hopping import controller
    cfg = R.FULL
    mp, sol = B.multiswing_plan(cfg["ms_dt"], cfg["ms_outer"])
    robot = B._pick(B._mismatched(mp.params, 0.01, 200, 10), 3)   # the study: 200 drawn
    law = B.multiswing_event_run(mp, sol, B._law_only(mp, sol, "interpolate").policy, robot)
    assert not law["success"] and law["grasped"] < 3
    opts, _ = R.multiswing_options(cfg)
    # the plan's programs freed first, as the study does: with them and the controller's
    # kept-grid step counts in one process LLVM ran out of section memory (session 12)
    jax.clear_caches()
    c = controller(mp, sol, opts, params=B.planning_params(mp.params, cfg["ms_grasp_weight"]))
    run = B.multiswing_event_run(mp, sol, c.policy, robot)
    assert run["success"] and max(run["errors_m"]) < B.TOL, run
    assert {r.phase for r in c.replans} == {0, 1, 2}


def test_periodic_fixed_time_replans_keep_the_planned_durations_in_their_phases_only():
    """``period_budget = (k, 0)``: the periodic re-plans are fixed-time iLQR solves at the
    planned remaining durations (the event re-plans still re-time), only in the phases
    whose ``replan_period`` is set, and all compiled by ``warmup``."""
    rng = np.random.default_rng(5)
    prob = switched_problem(random_params(rng, 2, 1), rng.normal(size=2), N=(7, 5))
    sol = so.solve_spatiotemporal(prob, temporal=so.TemporalOptions(max_outer=5))
    opts = MPCOptions(max_iter=5, max_outer=2, replan_period=(None, 0.2 * sol.durations[1]),
                      period_budget=(3, 0))
    ctrl = MPCController(prob, sol, opts)
    ctrl.warmup()
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    for j in range(2):
        for t in np.linspace(0.0, 0.95 * sol.durations[j], 12):
            ctrl.policy(j, float(t), sol.x[j][0] + 0.05)
    assert lowered == []
    periodic = [r for r in ctrl.replans if r.periodic]
    assert len(periodic) >= 3 and {r.phase for r in periodic} == {1}
    assert [r.phase for r in ctrl.replans if not r.periodic] == [1]     # at the switch
    # a periodic re-plan keeps the newest plan's remaining duration; an event re-plan
    # from a pushed state moves it
    ctrl.reset()
    x = sol.x[1][2] + 0.3
    t = float(sol.t[1][2] - sol.t[1][0])
    ctrl.replan(1, t, x, periodic=True)
    fixed = ctrl._pending[-1].sol
    assert fixed.durations[0] == pytest.approx(sol.durations[1] - t, rel=1e-12)
    assert ctrl.replans[-1].cost <= ctrl.replans[-1].warm_cost
    ctrl.replan(1, t, x)
    assert abs(ctrl._pending[-1].sol.durations[0] - fixed.durations[0]) > 1e-6
    mixed = MPCController(prob, sol, MPCOptions(period_steps=(None, (2, 0.5 * sol.durations[1]))))
    assert mixed._steps_of == [None, (2, int(np.floor(0.5 * 5 + 1e-9)))]
    for bad in ({"replan_period": (0.1,)}, {"replan_period": (0.1, -1.0)},
                {"period_budget": (0, 0)}, {"period_budget": (3,)}):
        with pytest.raises(ValueError, match="replan_period|period_budget"):
            MPCController(prob, sol, MPCOptions(**bad))


def test_period_steps_replans_keep_the_plans_grid_and_compile_at_warmup(di_plan):
    """``period_steps = P``: every ``P`` steps of the newest plan a re-plan of the rest of the
    phase on the steps left: the same grid, so its warm start is the plan's own controls
    (``replan_period`` spreads all N steps over the time left); each step count is compiled
    by ``warmup``, none while running."""
    prob, sol = di_plan
    N, P = len(sol.u[0]), 6
    T = float(sol.durations[0])
    dt = T / N
    ctrl = MPCController(prob, sol, MPCOptions(max_iter=3, max_outer=1, period_steps=P,
                                               period_budget=(2, 0)))
    ctrl.warmup()
    # the warm start of a re-plan at node k on N - k steps: the plan's controls from k on
    k = 2 * P
    _, _, (us, xs, Ls), d, _ = ctrl._warm(0, k * dt, np.asarray(sol.x[0][k]), N - k)
    np.testing.assert_array_equal(us[0], sol.u[0][k:])
    np.testing.assert_allclose(xs[0], sol.x[0][k:], atol=1e-12)
    assert d[0] == pytest.approx((N - k) * dt)
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    _drive_along_plan(ctrl, sol)
    assert lowered == []
    kept = [n for n in range(N - P, 0, -P) if n > 0.1 * N]   # above the min_remaining floor
    assert len(ctrl.replans) == len(kept) == 3 and all(r.periodic for r in ctrl.replans)
    for r, n in zip(ctrl.replans, kept):           # at the plan's nodes (1 ms sampling)
        assert (N - n) * dt - 1e-9 <= r.t_in_phase < (N - n) * dt + 1e-3 + 1e-9
    assert ctrl._active.sol.u[0].shape[0] == kept[-1]
    # (P, S): only in the last S seconds, the first re-plan keeping the steps within S
    late = MPCController(prob, sol, MPCOptions(max_iter=3, max_outer=1,
                                               period_steps=((P, 0.5 * T),),
                                               period_budget=(2, 0)))
    late.warmup()
    del lowered[:]
    _drive_along_plan(late, sol)
    assert lowered == []
    first = int(np.floor(0.5 * N))                    # 12 steps in the last half
    assert [r.t_in_phase // dt for r in late.replans] == [N - first, N - first + P]
    assert late._active.sol.u[0].shape[0] == first - P
    for bad in (2.5, ((P, -1.0),), ((P, 1.0, 2),)):
        with pytest.raises(ValueError, match="period_steps"):
            MPCController(prob, sol, MPCOptions(period_steps=bad))


def test_period_lead_steps_plan_from_a_node_ahead_and_take_over_there(di_plan):
    """``period_lead_steps = k``: a re-plan of ``period_steps`` plans from the state the
    newest plan's law reaches ``k`` steps later (on the model) and keeps the steps after
    them: it starts on a node of the grid, and with ``apply_delay`` takes over there when
    computed within the lead (else when ready); every step count of the chain is compiled
    by ``warmup``."""
    prob, sol = di_plan
    N, P, k = len(sol.u[0]), 6, 3
    T = float(sol.durations[0])
    dt = T / N
    opts = MPCOptions(max_iter=3, max_outer=1, period_steps=P, period_budget=(2, 0),
                      period_lead_steps=k)
    ctrl = MPCController(prob, sol, opts)
    ctrl.warmup()
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **kw: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    _drive_along_plan(ctrl, sol)
    assert lowered == []
    # each re-plan k steps ahead: the next is due P steps into the plan it made
    keeps, n = [], N
    while n - P >= 1 and (n - P) * dt > 0.1 * T:
        keeps.append(n - P)
        n = n - P - k
    assert len(ctrl.replans) == len(keeps) >= 2
    for i, (r, keep) in enumerate(zip(ctrl.replans, keeps)):
        assert r.periodic and r.lead == pytest.approx(k * dt, rel=1e-2)
        # at the plan's nodes, late by the 1 ms sampling of each re-plan so far
        assert (N - keep) * dt - 1e-9 <= r.t_in_phase < (N - keep) * dt + (i + 1) * 1e-3
    assert ctrl._active.sol.u[0].shape[0] == keeps[-1] - k
    # with the compute delay: a plan ready within its lead takes over at the node it
    # starts from (the clock sampled at 1 ms), one computed later when it is ready
    late = MPCController(prob, sol, opts._replace(apply_delay=True, delay_clock="cpu"))
    late.warmup()
    _drive_along_plan(late, sol)
    assert len(late.replans) == len(keeps)
    for r in late.replans:
        start = r.clock + max(r.lead, r.cpu_s)
        assert start - 1e-9 <= r.applied_at < start + 1e-3
    # the plan starts from the law's state k steps ahead, on a node of the plan's grid
    ctrl.reset()
    t0 = (N - keeps[0]) * dt
    x0 = np.asarray(sol.x[0][N - keeps[0]]) + np.array([0.02, -0.05])
    rec = ctrl.replan(0, t0, x0, keeps[0], periodic=True)
    new = ctrl._pending[-1].sol
    assert new.u[0].shape[0] == keeps[0] - k
    x_hat = ctrl._predict(0, t0, x0, k * dt, keeps[0])
    np.testing.assert_allclose(new.x[0][0], x_hat, atol=1e-12)
    assert not np.allclose(x_hat, sol.x[0][N - keeps[0] + k], atol=1e-3)   # the push is seen
    assert rec.t_in_phase == pytest.approx(t0) and rec.lead == pytest.approx(k * dt)
    for bad in (1.5, (1, 2), -1):
        with pytest.raises(ValueError, match="period_lead_steps"):
            MPCController(prob, sol, MPCOptions(period_steps=P, period_lead_steps=bad))


def test_pipelined_period_steps_are_due_every_P_steps_of_request_time(di_plan):
    """``period_pipelined``: a re-plan with a lead of ``k <= P`` steps is due ``P`` steps
    after the one before it was requested (not ``P`` steps after that plan starts, ``k``
    later), so the rate is one per ``P`` steps whatever the lead; every step count of the
    chain is compiled by ``warmup``; a lead longer than ``P`` is refused."""
    prob, sol = di_plan
    N, P, k = len(sol.u[0]), 4, 3
    T = float(sol.durations[0])
    dt = T / N
    opts = MPCOptions(max_iter=3, max_outer=1, period_steps=P, period_budget=(2, 0),
                      period_lead_steps=k, period_pipelined=True)
    ctrl = MPCController(prob, sol, opts)
    ctrl.warmup()
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **kw: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    _drive_along_plan(ctrl, sol)
    assert lowered == []
    keeps = [n for n in range(N - P, 0, -P) if n * dt > 0.1 * T]
    assert len(ctrl.replans) == len(keeps) >= 3
    for i, (r, keep) in enumerate(zip(ctrl.replans, keeps)):
        assert r.periodic
        assert (N - keep) * dt - 1e-9 <= r.t_in_phase < (N - keep) * dt + (i + 1) * 1e-3
        if (keep - k) * dt > 0.1 * T:       # the lead, where it leaves more than the floor
            assert r.lead == pytest.approx(k * dt, rel=1e-2)
    # the default on the same schedule re-plans every P + k steps: fewer re-plans
    serial = MPCController(prob, sol, opts._replace(period_pipelined=False))
    serial.warmup()
    _drive_along_plan(serial, sol)
    assert len(serial.replans) < len(ctrl.replans)
    with pytest.raises(ValueError, match="period_lead_steps"):
        MPCController(prob, sol, opts._replace(period_lead_steps=P + 1))
    with pytest.raises(ValueError, match="period_pipelined"):
        MPCController(prob, sol, opts._replace(period_pipelined="yes"))


def test_a_newer_plan_ready_first_supersedes_an_older_one_still_pending(di_plan):
    """Plans are applied newest first: one re-planned later but ready earlier (no lead)
    takes over at once, and the older one (a lead that ends later) is dropped, never
    applied after it."""
    from stiffopt.mpc import Replan, _Plan
    prob, sol = di_plan
    ctrl = MPCController(prob, sol, MPCOptions(replan_at_events=False))
    x = np.asarray(sol.x[0][0])
    ctrl.policy(0, 0.0, x)
    rec = lambda c: Replan(c, 0, 0, c, 0.0, so.Status.MAX_ITERATIONS, True, 1.0, 1.0)  # noqa
    old, new = _Plan(sol, 0, 0, 0.0, 0.5, rec(0.1)), _Plan(sol, 0, 0, 0.0, 0.25, rec(0.2))
    ctrl._pending = [old, new]
    ctrl.policy(0, 0.3, x)
    assert ctrl._active is new and new.record.applied_at == pytest.approx(0.3)
    assert ctrl._pending == [] and old.record.applied_at is None
    ctrl.policy(0, 0.6, x)
    assert ctrl._active is new


def test_options_that_would_silently_turn_the_controller_off_are_rejected(di_plan):
    prob, sol = di_plan
    for bad, match in (({"replan_at_events": [0]}, "replan_at_events"),
                       ({"replan_at_events": (3,)}, "replan_at_events"),
                       ({"time_budget_s": float("nan")}, "time_budget_s"),
                       ({"time_budget_s": -1.0}, "time_budget_s"),
                       ({"lead": float("inf")}, "lead"),
                       # numbers that int() would have truncated, or bool() taken as True
                       ({"max_iter": 1.9}, "max_iter"), ({"max_outer": 0.5}, "max_outer"),
                       ({"period_budget": (3, 0.5)}, "period_budget"),
                       ({"replan_before": ((0.7, 0.5),)}, "replan_before"),
                       ({"period_steps": True}, "period_steps"),
                       ({"apply_delay": "no"}, "apply_delay"),
                       ({"trust_radius": -0.05}, "trust_radius"),
                       ({"trust_radius": float("nan")}, "trust_radius"),
                       ({"solver": None}, "solver"),
                       # a periodic schedule that would never fire: S below one step
                       ({"period_steps": ((1, 0.5 * sol.durations[0] / 25),)}, "period_steps")):
        with pytest.raises(ValueError, match=match):
            MPCController(prob, sol, MPCOptions(**bad))
    c = MPCController(prob, sol, MPCOptions(replan_at_events=(0,), time_budget_s=0.5))
    assert c.status == "0 re-plans"          # before the first re-plan (it raised)
    for args, match in (((1, 0.0, np.zeros(2)), "j: expected"),
                        ((0, -0.5, np.zeros(2)), "t: expected"),
                        ((0, float("nan"), np.zeros(2)), "t: expected"),
                        ((0, 0.1, np.zeros(3)), "x: expected")):
        with pytest.raises(ValueError, match=match):
            c.replan(*args)


def test_hessian_reuse_passes_each_replans_matrix_to_the_next_ones_without_compiling(di_plan):
    """``hessian_reuse = 2``: after a re-plan with the exact Hessian, two re-plans start from
    the newest plan's quasi-Newton matrix (recorded), then one computes it again; reset()
    forgets the matrix; the reusing re-plans compile nothing, never end above their warm
    start and stay within 1 % of the cost of the same chain with the exact Hessian each
    time (each re-plan warm-starts from the newest plan, so the chains part a little)."""
    prob, sol = di_plan
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    ctrl = MPCController(prob, sol, MPCOptions(max_iter=5, max_outer=1, hessian_reuse=2))
    plain = MPCController(prob, sol, MPCOptions(max_iter=5, max_outer=1))

    def run(c, ks):
        return [c.replan(0, float(sol.t[0][k]), sol.x[0][k] + np.array([0.0, -0.05]))
                for k in ks]
    first = run(ctrl, [2])
    before = len(lowered)
    recs = first + run(ctrl, [4, 6, 8, 10])
    assert [r.hessian_reused for r in recs] == [False, True, True, False, True]
    assert lowered[before:] == []
    ctrl.reset()
    assert [r.hessian_reused for r in run(ctrl, [4, 6])] == [False, True]
    ref = run(plain, [2, 4, 6, 8, 10])
    assert not any(r.hessian_reused for r in ref)
    for a, b in zip(recs, ref):
        assert a.status == b.status
        assert a.cost <= a.warm_cost            # a step is kept only where it lowers J
        assert a.cost == pytest.approx(b.cost, rel=1e-2)   # (0.3 % apart at most here)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="hessian_reuse"):
            MPCController(prob, sol, MPCOptions(hessian_reuse=bad))


def test_a_replan_without_its_final_resolve_keeps_its_last_inner_iterate(di_plan):
    """``final_resolve=False``: a re-plan cut at its ``max_iter`` ends at the iterate of its
    timing step's inner solve, whose cost is no lower than the default's (which solves it
    again) and never above its warm start; a non-boolean is refused."""
    prob, sol = di_plan
    x = sol.x[0][10] + np.array([0.0, -0.3])
    t = float(sol.t[0][10])
    recs = {flag: MPCController(prob, sol, MPCOptions(max_iter=2, max_outer=1,
                                                      final_resolve=flag)).replan(0, t, x)
            for flag in (True, False)}
    assert recs[False].cost <= recs[False].warm_cost
    assert recs[True].cost <= recs[False].cost
    assert recs[False].budget_exhausted
    with pytest.raises(ValueError, match="final_resolve"):
        MPCController(prob, sol, MPCOptions(final_resolve="no"))
