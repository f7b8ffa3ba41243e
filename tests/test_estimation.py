"""Online parameter estimation (stiffopt.estimation): recovery of known parameters from a
simulated motion, transitions never taken across events, errors, no recompilation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt.estimation import ParameterEstimator, _lm_update
from stiffopt.phases import discrete_step


def pend_dyn(x, u, p):
    """A damped pendulum driven by a torque: inertia m l^2, gravity m g l, damping b."""
    m, l, b = p["body"]["m"], p["body"]["l"], p["b"]
    return jnp.array([x[1], (u[0] - b * x[1] - m * 9.81 * l * jnp.sin(x[0])) / (m * l * l)])


def pend_run(x, u, p):
    return u[0] ** 2


def pend_final(x, p):
    return 10.0 * jnp.sum((x - jnp.array([np.pi, 0.0])) ** 2)


def pendulum(two_phases=False, b=0.1):
    phases = [so.Phase(pend_dyn, pend_run, 40, 2.0)] * (2 if two_phases else 1)
    return so.HybridProblem(phases, [so.Transition()] if two_phases else [], pend_final, 2, 1,
                            x0=np.zeros(2), params={"body": {"m": 1.0, "l": 0.5}, "b": b,
                                                    "twice_m": 2.0})


def record_motion(est, prob, true_params, steps=300, dt=0.01, seed=0, phase_of=lambda k: 0,
                  torque=2.0):
    """Drive the true model (the problem's own RK4 step) with random torques, recording
    each sample into ``est``; returns the final state."""
    F = discrete_step(pend_dyn, prob.integrator)
    rng = np.random.default_rng(seed)
    x, t, last = np.array([1.0, 0.0]), 0.0, None
    for k in range(steps):
        j = phase_of(k)
        if last is not None and j != last:
            t = 0.0                             # a new phase: its clock starts again
        u = rng.uniform(-torque, torque, size=1)
        est.record(j, t, x, u)
        x = np.asarray(F(jnp.asarray(x), jnp.asarray(u), dt, true_params))
        t, last = t + dt, j
    return x


def derive(p):
    return {**p, "twice_m": 2.0 * p["body"]["m"]}


def test_estimates_recover_the_true_parameters_of_a_noise_free_motion():
    """Noise-free samples of the problem's own model at m, b off by +7 % / -15 %: without a
    prior the fit recovers both to 1e-6 (l held at nominal), and ``derive`` recomputes the
    derived leaf from the estimate."""
    prob = pendulum()
    true = {"body": {"m": 1.07, "l": 0.5}, "b": 0.085, "twice_m": 2.14}
    est = ParameterEstimator(prob, ["body.m", "b"], window=400, min_samples=50, prior=0.0,
                             iterations=8, derive=derive)
    assert est.update(prob.params) is prob.params          # too few samples: nominal
    record_motion(est, prob, true)
    p = est.update(prob.params)
    assert float(p["body"]["m"]) == pytest.approx(1.07, rel=1e-6)
    assert float(p["b"]) == pytest.approx(0.085, rel=1e-6)
    assert float(p["body"]["l"]) == 0.5
    assert float(p["twice_m"]) == pytest.approx(2.14, rel=1e-6)
    assert est.estimates[-1][1]["body.m"] == pytest.approx(1.07, rel=1e-6)


def test_the_prior_holds_a_parameter_the_motion_does_not_show():
    """Without torque and damping the pendulum's motion depends on its length only (g sin q /
    l): its mass leaves no trace, and the prior holds it at nominal while the length is
    found."""
    prob = pendulum(b=0.0)
    true = {"body": {"m": 1.3, "l": 0.55}, "b": 0.0, "twice_m": 2.6}
    est = ParameterEstimator(prob, ["body.m", "body.l"], min_samples=20, prior=1e-3,
                             iterations=8)
    record_motion(est, prob, true, torque=0.0)
    p = est.update(prob.params)
    assert float(p["body"]["m"]) == pytest.approx(1.0, abs=1e-9)
    assert float(p["body"]["l"]) == pytest.approx(0.55, rel=1e-4)


def test_transitions_are_never_taken_across_events():
    """Samples of two phases: a transition is stored only between samples of one phase with
    increasing time, so the count is the number of samples less one per phase start."""
    prob = pendulum(two_phases=True)
    est = ParameterEstimator(prob, ["b"], window=50, min_samples=10)
    record_motion(est, prob, prob.params, steps=30, phase_of=lambda k: 0 if k < 12 else 1)
    assert est.samples == 28
    assert set(est._phase[est._valid].tolist()) == {0, 1}
    est.record(1, 0.0, np.zeros(2), np.zeros(1))             # time went back: no transition
    assert est.samples == 28
    est.reset()
    assert est.samples == 0 and not est._valid.any()


def test_bad_input_is_refused_with_the_name_of_the_argument():
    prob = pendulum()
    with pytest.raises(ValueError, match="paths"):
        ParameterEstimator(prob, [])
    with pytest.raises(ValueError, match="'body.x' is not a leaf"):
        ParameterEstimator(prob, ["body.x"])
    with pytest.raises(ValueError, match="'body' is not a leaf"):
        ParameterEstimator(prob, ["body"])
    with pytest.raises(ValueError, match="positive scalar"):
        ParameterEstimator(pendulum(b=0.0), ["b"])
    with pytest.raises(ValueError, match="window"):
        ParameterEstimator(prob, ["b"], window=1)
    with pytest.raises(ValueError, match="prior"):
        ParameterEstimator(prob, ["b"], prior=float("nan"))
    # a parameter no phase's dynamics uses (here one for derive only; a restitution in a
    # reset map likewise) was accepted, its estimate the nominal forever (session 35)
    with pytest.raises(ValueError, match="'twice_m' does not enter the dynamics"):
        ParameterEstimator(prob, ["twice_m"])
    est = ParameterEstimator(prob, ["b"])
    with pytest.raises(ValueError, match="phase"):
        est.record(True, 0.0, np.zeros(2), np.zeros(1))
    with pytest.raises(ValueError, match="t_in_phase"):
        est.record(0, float("nan"), np.zeros(2), np.zeros(1))


def test_a_nan_sample_is_not_stored_and_a_nan_model_is_an_error():
    prob = pendulum()
    est = ParameterEstimator(prob, ["b"], min_samples=2)
    est.record(0, 0.0, np.zeros(2), np.zeros(1))
    est.record(0, 0.01, np.array([np.nan, 0.0]), np.zeros(1))
    est.record(0, 0.02, np.zeros(2), np.zeros(1))
    assert est.samples == 0 and est.nonfinite_states == 1
    for args, match in (((2, 0.03, np.zeros(2), np.zeros(1)), "phase"),
                        ((0, 0.03, np.zeros(3), np.zeros(1)), "shapes"),
                        ((0, 0.03, np.zeros(2), np.array([np.nan])), "finite control")):
        with pytest.raises(ValueError, match=match):
            est.record(*args)
    record_motion(est, prob, prob.params, steps=10)
    bad = {**prob.params, "body": {"m": jnp.nan, "l": 0.5}}
    with pytest.raises(FloatingPointError, match="not finite"):
        est.update(bad)


def test_new_samples_and_parameter_values_do_not_recompile():
    prob = pendulum()
    est = ParameterEstimator(prob, ["body.m", "b"], window=64, min_samples=10)
    record_motion(est, prob, prob.params, steps=20)
    est.update(prob.params)
    n = _lm_update._cache_size()
    record_motion(est, prob, {"body": {"m": 1.2, "l": 0.5}, "b": 0.2, "twice_m": 2.0},
                  steps=90, seed=1)
    est.update({"body": {"m": 1.0, "l": 0.5}, "b": 0.1, "twice_m": 2.0})
    assert _lm_update._cache_size() == n


def test_paths_reach_into_named_tuples():
    """A leaf of a named tuple (the brachiator's ``BrachiatorParams``) is estimated and
    replaced like a dict's."""
    from typing import NamedTuple

    class Body(NamedTuple):
        m: float
        l: float

    def dyn(x, u, p):
        return pend_dyn(x, u, {"body": {"m": p["body"].m, "l": p["body"].l}, "b": p["b"]})

    prob = so.HybridProblem([so.Phase(dyn, pend_run, 40, 2.0)], [], pend_final, 2, 1,
                            x0=np.zeros(2), params={"body": Body(1.0, 0.5), "b": 0.1})
    est = ParameterEstimator(prob, ["body.m"], min_samples=20, prior=0.0, iterations=8)
    F = discrete_step(dyn, prob.integrator)
    true = {"body": Body(0.9, 0.5), "b": 0.1}
    x, rng = np.array([1.0, 0.0]), np.random.default_rng(3)
    for k in range(100):
        u = rng.uniform(-2, 2, size=1)
        est.record(0, 0.01 * k, x, u)
        x = np.asarray(F(jnp.asarray(x), jnp.asarray(u), 0.01, true))
    p = est.update(prob.params)
    assert isinstance(p["body"], Body)
    assert float(p["body"].m) == pytest.approx(0.9, rel=1e-6) and p["body"].l == 0.5


# ------------------------------------------------------------------ adaptive MPC
def heavy_dyn(x, u, p):
    return jnp.array([x[1], u[0] / p["m"]])


def heavy_run(x, u, p):
    return 0.1 * u[0] ** 2


def heavy_final(x, p):
    e = x - jnp.array([1.0, 0.0])
    return 1000.0 * (e @ e)


def heavy_integrator():
    """Reach x = 1 at rest with |u| <= 1 and a free final time (cost 0.5 T), a mass m."""
    return so.HybridProblem([so.Phase(heavy_dyn, heavy_run, 25, 2.0)], [], heavy_final, 2, 1,
                            x0=np.zeros(2), params={"m": 1.0}, u_min=-1.0, u_max=1.0,
                            duration_cost=lambda d, p: 0.5 * jnp.sum(d))


def run_heavy(policy, end_of, m, dt=1e-3, t_max=6.0):
    """Exact zero-order-hold simulation of the plant of mass ``m``, sampled every ``dt``."""
    x, t = np.zeros(2), 0.0
    while t < min(end_of(), t_max) - 1e-12:
        u = float(np.asarray(policy(0, t, x))[0])
        h = min(dt, end_of() - t)
        x = np.array([x[0] + h * x[1] + 0.5 * h * h * u / m, x[1] + h * u / m])
        t += h
    return x


def test_adaptive_mpc_plans_with_the_estimated_mass_and_reaches_the_goal():
    """The plant is 30 % heavier than the model. The MPC that re-plans with the nominal
    mass every 0.2 s ends 0.12 m/s off the goal; with the estimator it finds the mass (RK4
    is exact on this plant: to 1e-9) and ends within 1 cm and 1 cm/s, and the run after
    warmup compiles nothing (the estimate is a traced number)."""
    from stiffopt.mpc import MPCController, MPCOptions
    prob = heavy_integrator()
    sol = so.solve_spatiotemporal(prob, np.zeros(1), temporal=so.TemporalOptions(tol=1e-6))
    assert sol.converged
    opts = MPCOptions(max_iter=5, max_outer=1, replan_period=0.2)
    plain = MPCController(prob, sol, opts)
    err_plain = np.abs(run_heavy(plain.policy, lambda: plain.phase_end(0), 1.3) - [1, 0]).max()
    est = ParameterEstimator(prob, ["m"], window=50, min_samples=10, prior=0.0, iterations=2)
    adaptive = MPCController(prob, sol, opts, estimator=est)
    adaptive.warmup()
    lowered = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    x = run_heavy(adaptive.policy, lambda: adaptive.phase_end(0), 1.3)
    assert lowered == []
    assert est.estimates[-1][1]["m"] == pytest.approx(1.3, rel=1e-9)
    assert float(adaptive.params["m"]) == pytest.approx(1.3, rel=1e-9)
    assert np.abs(x - [1.0, 0.0]).max() < 0.01 < 0.1 < err_plain
    adaptive.reset()                          # a new run starts from the nominal model again
    assert float(adaptive.params["m"]) == 1.0 and est.samples == 0


def test_a_parameter_the_window_does_not_excite_does_not_stall_the_others_without_prior():
    """prior = 0 and a damping the window barely shows (every transition starts at rest,
    so b enters only through the RK4 stages): the mass is still found and b stays at its
    (true) nominal value; with Marquardt's diag(H) scaling alone every step was rejected
    and the mass stayed at nominal (this test fails there)."""
    prob = pendulum()
    true = {"body": {"m": 1.07, "l": 0.5}, "b": 0.1, "twice_m": 2.14}
    est = ParameterEstimator(prob, ["body.m", "b"], window=50, min_samples=10, prior=0.0,
                             iterations=8)
    F = discrete_step(pend_dyn, prob.integrator)
    rng = np.random.default_rng(0)
    for k in range(30):     # every sample from rest at q = 0.3: velocity 0, b unseen
        x, u = np.array([0.3, 0.0]), rng.uniform(-2.0, 2.0, size=1)
        est.record(0, 0.0, x, u)
        est.record(0, 0.01, np.asarray(F(jnp.asarray(x), jnp.asarray(u), 0.01, true)), u)
        est._last = None
    p = est.update(prob.params)
    assert float(p["body"]["m"]) == pytest.approx(1.07, rel=1e-3)
    assert float(p["b"]) == pytest.approx(0.1, rel=1e-9)


def pend_dyn_doubled_damping(x, u, p):
    """``pend_dyn`` with twice the damping: the dynamics of a second kind of phase."""
    return pend_dyn(x, u, {**p, "b": 2.0 * p["b"]})


def test_phases_that_share_dynamics_share_one_branch_and_each_sample_uses_its_own():
    """Three phases, the first and last with one dynamics, the middle with another: the
    fit compiles one branch per distinct dynamics (two) and recovers the true damping from
    samples of all three phases, each residual taken with its own phase's dynamics (a
    sample fitted with the other phase's would leave the damping off by a factor)."""
    phases = [so.Phase(pend_dyn, pend_run, 40, 2.0),
              so.Phase(pend_dyn_doubled_damping, pend_run, 40, 2.0),
              so.Phase(pend_dyn, pend_run, 40, 2.0)]
    prob = so.HybridProblem(phases, [so.Transition()] * 2, pend_final, 2, 1, x0=np.zeros(2),
                            params={"body": {"m": 1.0, "l": 0.5}, "b": 0.1, "twice_m": 2.0})
    est = ParameterEstimator(prob, ["b"], window=600, min_samples=50, prior=0.0, iterations=8)
    assert len(est._steps) == 2
    true = {"body": {"m": 1.0, "l": 0.5}, "b": 0.13, "twice_m": 2.0}
    F = [discrete_step(f, prob.integrator) for f in (pend_dyn, pend_dyn_doubled_damping,
                                                    pend_dyn)]
    rng = np.random.default_rng(3)
    x = np.array([1.0, 0.0])
    for j in range(3):
        for k in range(100):
            u = rng.uniform(-2.0, 2.0, size=1)
            est.record(j, 0.01 * k, x, u)
            x = np.asarray(F[j](jnp.asarray(x), jnp.asarray(u), 0.01, true))
    p = est.update(prob.params)
    assert float(p["b"]) == pytest.approx(0.13, rel=1e-6)
