"""Event-based simulation: chattering (Zeno) is a failure with its reason (issue 14 item 11)."""
import jax.numpy as jnp
import numpy as np
import pytest

from stiffopt.simulate import EventPhase, simulate_events

G, E, H0 = 9.81, 0.5, 1.0


def _ball():
    return EventPhase(lambda x, u, p: jnp.array([x[1], -G]), lambda x, p: x[0], -1.0,
                      lambda x, p: jnp.array([0.0, -E * x[1]]))


def test_zeno_bouncing_ball_stops_at_the_first_too_short_flight():
    """A ball with restitution e bounces at v_k = v0 e^k; flight k lasts 2 v_k / g. The
    flights longer than min_phase are counted exactly; the next one is chattering."""
    min_phase = 1e-3
    sim = simulate_events([_ball()], np.array([H0, 0.0]), lambda j, t, x: np.zeros(1), {},
                          t_end=3.0, min_phase=min_phase, control_dt=1e-2)
    v0 = np.sqrt(2 * G * H0)
    flights = [np.sqrt(2 * H0 / G)] + [2 * v0 * E ** k / G for k in range(1, 60)]
    n_real = int(np.argmax(np.asarray(flights) < min_phase))
    assert sim["failed"] and sim["reason"].startswith("chattering: phase 0"), sim["reason"]
    assert len(sim["events"]) == n_real + 1
    np.testing.assert_allclose(sim["phase_durations"][:n_real], flights[:n_real], rtol=1e-6,
                               atol=1e-9)
    t_zeno = np.sqrt(2 * H0 / G) + 2 * v0 * E / (G * (1 - E))
    assert sim["t"][-1] < t_zeno


def test_without_the_check_the_event_cap_is_flagged():
    sim = simulate_events([_ball()], np.array([H0, 0.0]), lambda j, t, x: np.zeros(1), {},
                          t_end=3.0, min_phase=0.0, max_events=40, control_dt=1e-2)
    assert not sim["failed"] and sim["capped"] and len(sim["events"]) == 40


def test_a_run_ends_where_done_says_in_the_phase_s_own_time():
    """The ball's second flight (phase 0 again after the first bounce: rising) ended by
    ``done`` 0.1 s into it: the run stops there, neither failed nor capped, one event."""
    sim = simulate_events([_ball()], np.array([H0, 0.0]), lambda j, t, x: np.zeros(1), {},
                          t_end=3.0, control_dt=1e-2,
                          done=lambda j, s, x: s >= 0.1 - 1e-12 and x[1] > 0)
    assert sim["done"] and not sim["failed"] and not sim["capped"]
    assert len(sim["events"]) == 1
    assert sim["t"][-1] == pytest.approx(np.sqrt(2 * H0 / G) + 0.1, abs=1e-9)


def test_bad_min_phase_is_rejected():
    with pytest.raises(ValueError, match="min_phase"):
        simulate_events([_ball()], np.array([H0, 0.0]), lambda j, t, x: np.zeros(1), {},
                        t_end=1.0, min_phase=-1.0)


def _spring(k_of):
    """A mass on a spring (stiffness ``p["k"]``), ending when it crosses x = 0 downward."""
    return EventPhase(lambda x, u, p: jnp.array([x[1], -k_of(p) * x[0] + u[0]]),
                      lambda x, p: x[0], -1.0, None)


def test_another_robot_runs_the_code_compiled_for_the_first():
    """Parameters reach the simulator's compiled functions as an argument: a second run with
    other numbers (the same structure) compiles nothing, and each run still crosses x = 0
    at the analytic quarter period pi / (2 sqrt(k)) of its own stiffness."""
    import jax
    ph = _spring(lambda p: p["k"])
    compiled = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: compiled.append(name)
        if name == "/jax/core/compile/backend_compile_duration" else None)
    runs = []
    for k in (4.0, 9.0, 16.0):
        n0 = len(compiled)
        sim = simulate_events([ph], np.array([1.0, 0.0]), lambda j, t, x: np.zeros(1),
                              {"k": jnp.asarray(k)}, t_end=2.0, max_events=1, control_dt=0.05,
                              rtol=1e-10, atol=1e-12)
        runs.append((len(compiled) - n0, sim["events"][0][0]))
    assert [c for c, _ in runs[1:]] == [0, 0], runs
    np.testing.assert_allclose([t for _, t in runs], [np.pi / (2 * np.sqrt(k)) for k in
                                                     (4.0, 9.0, 16.0)], rtol=1e-7)


def _blow_up():
    """x' = 1 + 50 x^2 from x = 0: x = tan(sqrt(50) t) / sqrt(50) leaves to infinity at
    t* = pi / (2 sqrt(50)) = 0.2221 s, a finite-time blow-up no integrator can pass."""
    return EventPhase(lambda x, u, p: jnp.array([1.0 + 50.0 * x[0] ** 2]),
                      lambda x, p: 1.0 + 0.0 * x[0], 1.0)


@pytest.mark.parametrize("case", ["blow-up", "nan control", "nan derivative"])
def test_a_motion_that_cannot_be_integrated_is_a_failure_with_its_reason(case):
    """Each of these hung (the ODE solver's failure ignored, t never advancing; a NaN
    derivative makes SciPy's step-size loop run forever) before it was reported."""
    if case == "blow-up":
        ph, policy = _blow_up(), (lambda j, t, x: np.zeros(1))
        want = "the ODE solver failed"
    elif case == "nan control":
        ph = EventPhase(lambda x, u, p: jnp.array([u[0]]), lambda x, p: 1.0 + 0.0 * x[0], 1.0)
        policy = lambda j, t, x: np.array([np.nan if t > 0.1 else 1.0])  # noqa: E731
        want = "non-finite control at t = 0.1"
    else:
        ph = EventPhase(lambda x, u, p: jnp.array([jnp.where(x[0] > 0.05, jnp.nan, 1.0)]),
                        lambda x, p: 1.0 + 0.0 * x[0], 1.0)
        policy, want = (lambda j, t, x: np.zeros(1)), "non-finite state derivative"
    sim = simulate_events([ph], np.zeros(1), policy, {}, t_end=1.0, control_dt=1e-2)
    assert sim["failed"] and sim["reason"].startswith(want), sim["reason"]
    assert sim["t"][-1] < 0.3 and np.all(np.isfinite(sim["x"]))


def test_replay_of_a_motion_that_blows_up_is_failed_with_nan_costs():
    import stiffopt as so
    prob = so.HybridProblem([so.Phase(lambda x, u, p: jnp.array([1.0 + 50.0 * x[0] ** 2]),
                                      lambda x, u, p: u @ u, 10, 0.4)], [],
                            lambda x, p: x[0] ** 2, 1, 1, x0=np.zeros(1))
    sol = so.solve(prob, options=so.ILQROptions(max_iter=1))
    from stiffopt.simulate import replay
    rep = replay(prob, sol)
    assert rep.failed and rep.reason.startswith("the ODE solver failed in phase 0, step 5")
    assert np.isnan(rep.cost) and np.isnan(rep.terminal)
    assert np.all(np.isfinite(rep.x[0][:6])) and np.all(np.isnan(rep.x[0][6:]))


def test_bad_run_length_is_rejected():
    for kw, match in (({"t_end": float("nan")}, "t_end"), ({"t_end": -1.0}, "t_end"),
                      ({"t_end": 1.0, "max_events": -3}, "max_events")):
        with pytest.raises(ValueError, match=match):
            simulate_events([_ball()], np.array([H0, 0.0]), lambda j, t, x: np.zeros(1), {},
                            **kw)


def test_a_guard_that_reads_a_moving_threshold_needs_compiled_false():
    """Guards are compiled once: one that reads a Python value a controller moves keeps the
    value of its first call (a new user's re-timed release fired at the old time, session
    37). ``EventPhase(compiled=False)`` calls it as it is."""
    from stiffopt.simulate import EventPhase, simulate_events
    fired = {}
    for compiled in (True, False):
        thr = {"t": 1.0}

        def policy(j, t, x, thr=thr):
            if t >= 0.2:
                thr["t"] = 0.5          # the switch re-timed at t = 0.2
            return np.zeros(1)
        phases = [EventPhase(lambda x, u, p: jnp.ones(1), lambda x, p, thr=thr: x[0] - thr["t"],
                             1.0, None, compiled=compiled),
                  EventPhase(lambda x, u, p: jnp.ones(1), lambda x, p: 1.0 + 0.0 * x[0], 0.0)]
        r = simulate_events(phases, np.zeros(1), policy, {}, t_end=2.0, max_events=2,
                            control_dt=0.01)
        fired[compiled] = r["events"][0][0]
    assert fired[True] == pytest.approx(1.0, abs=1e-9)      # frozen at its first call
    assert fired[False] == pytest.approx(0.5, abs=1e-9)
    with pytest.raises(ValueError, match="compiled: expected True or False"):
        EventPhase(lambda x, u, p: x, lambda x, p: x[0], 1.0, compiled="no")
