"""Inputs that changed a result without a word (session 37's hostile tester; each test
fails on the code before its fix): saved solutions whose contents do not fit together,
malformed event-based simulations, controller calls and options that could never act,
Monte-Carlo arguments truncated by ``int()``, pushes that never act."""
import json
import shutil

import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt.errors import InputError
from stiffopt.io import load, save_solution
from stiffopt.simulate import EventPhase, simulate_events
from lq import random_params, switched_problem


@pytest.fixture(scope="module")
def two_phase():
    """A two-phase LQ problem (a jump, a via point) solved with free durations."""
    rng = np.random.default_rng(0)
    prob = switched_problem(random_params(rng, 2, 1), np.array([0.5, -0.3]), N=(8, 6),
                            u_min=-3.0, u_max=3.0)
    sol = so.solve_spatiotemporal(prob, np.zeros(1), progress=False)
    assert sol.status == so.Status.CONVERGED
    return prob, sol


def _npz(key, fn):
    def edit(d):
        z = dict(np.load(d / "solution.npz"))
        z[key] = fn(z[key])
        np.savez(d / "solution.npz", **z)
    return edit


def _json(key, value):
    def edit(d):
        meta = json.loads((d / "solution.json").read_text())
        meta[key] = value
        (d / "solution.json").write_text(json.dumps(meta))
    return edit


@pytest.mark.parametrize("edit, match", [
    (_npz("t_0", lambda t: 10 * t), "t_0 is not the time grid of the durations"),
    (_npz("t_0", lambda t: t[::-1].copy()), "t_0 is not the time grid"),
    (_npz("durations", lambda d: -d), "durations .*: expected finite values > 0"),
    (_npz("u_0", lambda u: u.astype(complex)), "u_0 holds complex128 values"),
    (_npz("u_0", lambda u: np.where(np.arange(len(u))[:, None] == 0, np.nan, u)),
     "status CONVERGED with non-finite u_0"),
    (_npz("u_max", lambda u: u - 10.0), "expected u_min <= u_max"),
    (_npz("beta", lambda b: np.ones(7)), r"beta of shape \(7,\), expected \(2,\)"),
    (_json("durations", [9.0, 9.0]), "disagree: durations"),
    (_json("num_phases", 1.7), "num_phases = 1.7, expected an integer"),
    (_json("cost", "nan"), "status CONVERGED with non-finite cost"),
])
def test_load_refuses_a_solution_whose_contents_do_not_fit(two_phase, tmp_path, edit, match):
    """Each was loaded as CONVERGED; a time grid x10 then replayed at cost 65.8 for 7.17
    with failed = False."""
    _, sol = two_phase
    save_solution(tmp_path / "ok", sol)
    assert load(tmp_path / "ok").cost == sol.cost
    shutil.copytree(tmp_path / "ok", tmp_path / "bad")
    edit(tmp_path / "bad")
    with pytest.raises(InputError, match=match):
        load(tmp_path / "bad")


def test_save_solution_refuses_names_and_folders_it_cannot_use(two_phase, tmp_path):
    _, sol = two_phase
    for name in ("", "a/b", ".hidden"):
        with pytest.raises(ValueError, match="name: expected a plain file name"):
            save_solution(tmp_path, sol, name=name)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="exists and is not a folder"):
        save_solution(tmp_path / "afile", sol)


def _fall(x, u, p):
    return jnp.array([x[1], -9.81 + u[0]])


def _ground(x, p):
    return x[0]


def _bounce(x, p):
    return jnp.array([x[0], -0.8 * x[1]])


def _run(**kw):
    args = dict(phases=[EventPhase(_fall, _ground, -1, _bounce)], x0=np.array([1.0, 0.0]),
                policy=lambda j, t, x: np.array([0.0]), params={}, t_end=1.0)
    args.update(kw)
    return simulate_events(args.pop("phases"), args.pop("x0"), args.pop("policy"),
                           args.pop("params"), **args)


def test_simulate_events_refuses_malformed_runs_and_fails_on_a_nan_guard():
    """A NaN guard never fires (the run went on, failed = False); arm_after NaN watched
    no guard; the other cases failed inside NumPy or JAX with broadcasting errors."""
    assert len(_run()["events"]) == 1 and not _run()["failed"]
    nan_guard = _run(phases=[EventPhase(_fall, lambda x, p: jnp.nan * x[0], -1, _bounce)])
    assert nan_guard["failed"] and nan_guard["reason"].startswith("non-finite guard")
    for kw, match in (
            ({"arm_after": float("nan")}, "arm_after >= 0"),
            ({"control_dt": [1e-3, 1e-3]}, r"control_dt: expected one value or one per phase"),
            ({"policy": lambda j, t, x: 0.0}, r"policy: expected a \(m,\) control"),
            ({"policy": lambda j, t, x: np.zeros((1, 1))}, r"policy: expected a \(m,\)"),
            ({"x0": np.array([np.nan, 0.0])}, "x0: expected a finite"),
            ({"x0": np.zeros(3)}, r"dynamics: returned shape \(2,\) for a state of shape"),
            ({"phases": []}, "phases: expected a non-empty sequence"),
            ({"phases": [EventPhase(_fall, lambda x, p: x, -1, _bounce)]},
             "guard: expected a scalar"),
            ({"phases": [EventPhase(_fall, _ground, -1, lambda x, p: jnp.zeros(3))]},
             r"reset: expected shape \(2,\)"),
            ({"disturbance": lambda t, x, j: np.zeros(3)}, "disturbance: expected shape")):
        with pytest.raises(ValueError, match=match):
            _run(**kw)


def _three_phases():
    rng = np.random.default_rng(1)
    prob = switched_problem(random_params(rng, 2, 1), np.array([0.5, -0.3]), N=(8, 6),
                            u_min=-3.0, u_max=3.0)
    ph = prob.phases
    three = prob.replace(phases=list(ph) + [ph[1]], transitions=list(prob.transitions) * 2)
    return three, so.solve(three, np.zeros(1))


def test_the_controller_refuses_what_it_cannot_follow(two_phase):
    """A time going back was refused after the controller had moved its clock (the next
    event re-plan ran at clock 0.2 for 0.1); a skipped phase was taken and charged the
    plan's durations; a plan with NaN durations built a controller whose re-plans then
    failed on internals; a plan of another start was followed; period_steps of the plan's
    step count, and a replan_period longer than the movement, never re-planned."""
    prob, sol = two_phase
    opts = so.MPCOptions(max_iter=3, max_outer=1)
    x0, x1 = np.asarray(sol.x[0][0]), np.asarray(sol.x[1][0])
    ref = so.MPCController(prob, sol, opts)
    ref.policy(0, 0.0, x0), ref.policy(0, 0.1, x0), ref.policy(1, 0.0, x1)
    c = so.MPCController(prob, sol, opts)
    c.policy(0, 0.0, x0), c.policy(0, 0.1, x0)
    with pytest.raises(ValueError, match="went back from 0.1 to 0.05 within phase 0"):
        c.policy(0, 0.05, x0)
    c.policy(1, 0.0, x1)
    assert c.replans[-1].clock == ref.replans[-1].clock == pytest.approx(0.1)
    three, plan3 = _three_phases()
    c3 = so.MPCController(three, plan3, opts)
    c3.policy(0, 0.0, np.asarray(plan3.x[0][0]))
    with pytest.raises(ValueError, match="received 2 after 0 \\(the next is 1"):
        c3.policy(2, 0.0, np.asarray(plan3.x[2][0]))
    bad = so.Solution(**{**sol.__dict__, "durations": np.array([np.nan, 1.0])})
    with pytest.raises(ValueError, match="plan: expected finite durations > 0"):
        so.MPCController(prob, bad, opts)
    with pytest.raises(ValueError, match="plan: the problem starts at"):
        so.MPCController(prob.replace(x0=np.array([2.0, 1.0])), sol, opts)
    N = int(prob.num_steps[0])
    with pytest.raises(ValueError, match="period_steps: expected P below the plan's step"):
        so.MPCController(prob, sol, so.MPCOptions(period_steps=(N, None)))
    with pytest.raises(ValueError, match="replan_period: expected periods below"):
        so.MPCController(prob, sol, so.MPCOptions(replan_period=1e9))
    for kw, match in (({"replan_before": (0, 0.5)}, "a tuple of \\(phase, seconds"),
                      ({"time_budget_s": "1"}, "time_budget_s: expected None or a finite"),
                      ({"max_iter": "5"}, "max_iter / max_outer: expected integers"),
                      ({"replan_period": float("inf")}, "finite times > 0")):
        with pytest.raises(ValueError, match=match):
            so.MPCController(prob, sol, so.MPCOptions(**kw))


def test_perturbed_rollouts_refuses_what_it_would_truncate(two_phase):
    from stiffopt.hybrid import batch_data
    from stiffopt.montecarlo import perturbed_rollouts
    prob, sol = two_phase
    pb = batch_data(prob.data(), 3).params
    ends = perturbed_rollouts(prob, sol, pb, feedback=True, shifts=np.ones((3, 2)))
    assert np.all(np.isfinite(ends))
    for kw, match in (({"shifts": np.full((3, 2), 0.6)}, "shifts: expected integers"),
                      ({"substeps": 1.7}, "substeps: expected an integer"),
                      ({"feedback": "no"}, "feedback: expected True or False")):
        with pytest.raises(ValueError, match=match):
            perturbed_rollouts(prob, sol, pb, **{"feedback": True, **kw})
    with pytest.raises(ValueError, match="params_batch: expected every leaf"):
        perturbed_rollouts(prob, sol, prob.data().params, feedback=True)


def test_a_push_that_can_never_act_is_refused():
    from stiffopt.problems import hopping
    g = hopping.passive_gait()
    for push in ((100.0, 0.05, 80.0), (float("nan"), 0.05, 80.0), (0.3, -0.05, 80.0)):
        with pytest.raises(ValueError, match=r"pushes\[0\]: expected"):
            hopping.run_cycles(lambda j, t, x: np.zeros(2), g["x0"], 1.0, pushes=(push,))


def test_a_temporal_solve_at_its_outer_cap_says_which_cap_and_its_gradient():
    """MAX_ITERATIONS did not say that the outer loop's cap ended it, nor how far from
    stationary it was (a new user read it as the inner solves')."""
    f = lambda x, u, p: jnp.sin(x) + u  # noqa: E731
    prob = so.HybridProblem([so.Phase(f, lambda x, u, p: 0.5 * u @ u, 30, 5.0)], [],
                            lambda x, p: 50.0 * (x[0] - 2.0) ** 2, 1, 1, x0=np.array([0.1]),
                            params={}, duration_cost=lambda d, p: 0.2 * jnp.sum(d))
    sol = so.solve_spatiotemporal(prob, progress=False,
                                  temporal=so.TemporalOptions(max_outer=1))
    assert sol.status == so.Status.MAX_ITERATIONS
    g = sol.info["free_gradient_max"]
    assert g > 0.1 and f"temporal.max_outer = 1 with the largest |dJ*/dv| {g:.3g}" in sol.message
