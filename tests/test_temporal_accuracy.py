"""The outer loop is not misled by its inner solves (issue 15 item 3): the gradient of an
inexact inner solve corrected for its remaining control error, and the restart of the outer
loop where its step collapsed away from a stationary timing."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt import ilqr
from stiffopt.solver import initial_controls, traced_options
from stiffopt.status import RUNNING
from stiffopt.temporal import inner, loop, options as temporal_options, sensitivities


def _integrator(w=4.0, c=0.3, T=1.0, N=40):
    """x' = u, J = int u^2 + w (x(T) - 1)^2 + c T, Euler: J*(T) = w / (1 + w T) + c T."""
    return so.HybridProblem(
        [so.Phase(lambda x, u, p: u, lambda x, u, p: u @ u, N, T)], [],
        lambda x, p: p["w"] * (x[0] - 1.0) ** 2, 1, 1, x0=np.zeros(1),
        params={"w": w, "c": c}, duration_cost=lambda d, p: p["c"] * jnp.sum(d),
        integrator="euler")


def _sine(T=2.0, N=30):
    """x' = sin x + u to x(T) = 2 (nonlinear dynamics), with a cost on T."""
    return so.HybridProblem(
        [so.Phase(lambda x, u, p: jnp.sin(x) + u, lambda x, u, p: 0.5 * u @ u, N, T)], [],
        lambda x, p: 50.0 * (x[0] - 2.0) ** 2, 1, 1, x0=np.array([0.1]), params={},
        duration_cost=lambda d, p: 0.2 * jnp.sum(d))


def _setup(prob):
    data = prob.data()
    _, layout, update, settings = temporal_options.resolve(prob, so.TemporalOptions(), data)
    return data, layout, update, settings, loop.jit_pack(layout, data)


def _solve_at(prob, layout, v, data, us, **kw):
    opts = traced_options(so.ILQROptions(**kw))
    return loop.inner_solve(prob, layout, v, data, us, opts, *loop.zero_policy(prob, us))


def _gradients(prob, layout, v, data, st):
    opts = traced_options(so.ILQROptions())
    raw = sensitivities.jit_outer_derivatives(prob, layout, True, v, data, st, opts,
                                              jnp.asarray(False))[0]
    fixed = sensitivities.jit_outer_derivatives(prob, layout, True, v, data, st, opts,
                                                jnp.asarray(False), corrected=True)[0]
    return float(raw[0]), float(fixed[0])


@pytest.mark.parametrize("make", [_integrator, _sine])
def test_corrected_gradient_error_is_second_order_in_the_control_error(make):
    """Controls a distance eps from the inner optimum U*: the raw envelope gradient is off
    by O(eps) (J_vU dU), the corrected one by O(eps^2) (analytic J*(T) for the integrator;
    a tight solve for the nonlinear one)."""
    prob = make()
    data, layout, _, _, v = _setup(prob)
    opt = _solve_at(prob, layout, v, data, initial_controls(prob, None), tol=1e-14)
    exact = _gradients(prob, layout, v, data, opt)[0]
    if make is _integrator:
        w, c, T = 4.0, 0.3, 1.0
        assert exact == pytest.approx(T * (-w ** 2 / (1 + w * T) ** 2 + c), rel=1e-9)
    d = np.random.default_rng(0).normal(size=opt.us[0].shape)
    errors = []
    for eps in (1e-2, 1e-3):
        us = (opt.us[0] + eps * d,)
        st = ilqr.jit_init(prob, data, us, traced_options(so.ILQROptions()))
        raw, fixed = _gradients(prob, layout, v, data, st)
        errors.append((abs(raw - exact), abs(fixed - exact)))
    (raw1, fix1), (raw2, fix2) = errors
    assert 5 < raw1 / raw2 < 20                 # first order
    assert fix1 / fix2 > 50                     # second order
    assert fix1 < 0.1 * raw1 and fix2 < 0.01 * raw2


def test_corrected_gradient_of_a_loose_nonlinear_solve_is_far_closer_to_the_exact_one():
    prob = _sine()
    data, layout, _, _, v = _setup(prob)
    us = initial_controls(prob, None)
    exact = _gradients(prob, layout, v, data, _solve_at(prob, layout, v, data, us, tol=1e-14))
    assert exact[0] == pytest.approx(exact[1], rel=1e-5)
    for it in (2, 3):
        loose = _solve_at(prob, layout, v, data, us, max_iter=it)
        raw, fixed = _gradients(prob, layout, v, data, loose)
        assert abs(fixed - exact[0]) < 0.1 * abs(raw - exact[0]), (it, raw, fixed, exact)


def _concave(T=1.0, N=20):
    """x' = u with a running cost u^2 - u^4 / 2, concave in u where |u| > 1 / sqrt(3)."""
    return so.HybridProblem(
        [so.Phase(lambda x, u, p: u, lambda x, u, p: u @ u - 0.5 * (u @ u) ** 2, N, T)], [],
        lambda x, p: 4.0 * (x[0] - 1.0) ** 2, 1, 1, x0=np.zeros(1), params={},
        duration_cost=lambda d, p: 0.3 * jnp.sum(d), integrator="euler")


@pytest.mark.parametrize("u0, corrected", [(0.1, True), (1.0, False)])
def test_a_correction_whose_pass_fails_says_so_and_gives_the_envelope_gradient(u0, corrected):
    """Where the correction's Riccati pass is not positive definite (controls where the
    running cost is concave, no regularization) the gradient is the envelope gradient and
    the flag says so (the swing 0.46 -> 0.36 m: 6 of its 10 outer gradients, session 37);
    where it is, the corrected gradient differs from the envelope one."""
    prob = _concave()
    data, layout, _, _, v = _setup(prob)
    opts = traced_options(so.ILQROptions())
    st = ilqr.jit_init(prob, sensitivities.unpack(layout, v, data),
                       (jnp.full((20, 1), u0),), opts)
    g, _, _, ok = sensitivities.jit_outer_derivatives(prob, layout, True, v, data, st, opts,
                                                      jnp.asarray(False), corrected=True)
    raw = sensitivities.jit_outer_derivatives(prob, layout, True, v, data, st, opts,
                                              jnp.asarray(False))
    assert bool(raw[3]) and bool(ok) == corrected
    assert (float(g[0]) == float(raw[0][0])) != corrected


def test_the_outer_loop_counts_the_gradients_left_uncorrected():
    """Every outer gradient whose correction failed is counted; the kept gradient's flag
    follows the kept step (a rejected step leaves it); the solution's info reports both."""
    prob, data, layout, update, settings, opts, state = _started_loop()
    assert int(state.uncorrected) == 0 and bool(state.grad_corrected)
    no = jnp.asarray(False)
    worse = state.inner._replace(cost=state.cost + 1.0)     # rejected: the kept flag stays
    out = loop.accept(update, state, state.v + 0.01, worse, state.grad, jnp.eye(1), no,
                      settings, no)
    assert int(out.uncorrected) == 1 and bool(out.grad_corrected)
    better = state.inner._replace(cost=state.cost - 1e-3)
    out = loop.accept(update, out, state.v + 1e-3, better, state.grad * 0.5, jnp.eye(1), no,
                      settings, no)
    assert int(out.uncorrected) == 2 and not bool(out.grad_corrected)
    sol = so.solve_spatiotemporal(prob, progress=False)
    assert sol.info["uncorrected_gradients"] == 0 and sol.info["gradient_corrected"] is True


def _started_loop():
    """The outer loop on the integrator problem after its first inner solve."""
    prob = _integrator()
    data, layout, update, settings, v = _setup(prob)
    opts = traced_options(so.ILQROptions())
    us = initial_controls(prob, None)
    v0, inner = loop.first_inner_solve(prob, layout, update, data, us, opts, settings)
    return prob, data, layout, update, settings, opts, \
        loop.start(prob, layout, update, data, v0, inner, opts, settings)


def test_a_collapsed_outer_step_restarts_once_from_a_full_solve_then_stops():
    """Where the quasi-Newton rule stops on a step below tol at a timing whose gradient is
    not small (NO_PROGRESS), the loop first re-solves that timing at the full inner
    tolerance and restarts the rule there (exact gradient, exact Hessian, full trust
    radius); after MAX_RESTARTS it stops NO_PROGRESS."""
    prob, data, layout, update, settings, opts, state = _started_loop()
    g_true = float(state.grad[0])
    wrong = jnp.asarray([10.0 * abs(g_true) + 1.0])     # a misleading gradient at v0
    H = jnp.eye(1)
    stuck = loop.accept(update, state, state.v, state.inner, wrong, H, jnp.asarray(False),
                        settings)
    assert int(stuck.status) == RUNNING and bool(stuck.refine) and int(stuck.restarts) == 1
    again = loop.outer_step(prob, layout, update, data, stuck, opts, settings)
    assert int(again.status) == RUNNING and not bool(again.refine)
    np.testing.assert_array_equal(np.asarray(again.v), np.asarray(state.v))
    assert float(again.grad[0]) == pytest.approx(g_true, rel=1e-6)
    assert float(again.update.radius) == float(settings.radius_max)
    np.testing.assert_allclose(float(again.update.Hinv[0, 0]),
                               float(state.update.Hinv[0, 0]), rtol=1e-6)
    spent = stuck._replace(restarts=jnp.asarray(loop.MAX_RESTARTS, jnp.int32),
                           refine=jnp.asarray(False))
    done = loop.accept(update, spent, spent.v, spent.inner, wrong, H, jnp.asarray(False),
                       settings)
    assert int(done.status) == int(so.Status.NO_PROGRESS)


def test_finite_difference_model_of_the_outer_cost():
    """The parabola through J(v - d), J(v), J(v + d) per outer variable gives the gradient and
    the diagonal curvature exactly on a quadratic; a negative curvature (a lower cost beside
    the kept one) keeps the gradient but not the curvature; a non-finite cost gives
    neither."""
    prob = _integrator()
    _, _, _, settings, v = _setup(prob)
    d = loop.FD_STEPS * float(settings.tol)
    step = jnp.full(v.shape, d)
    J = lambda s: 3.0 + 2.0 * s + 0.5 * 40.0 * s * s  # noqa: E731  (s = v - v0)
    fd = jnp.asarray([J(d), J(-d)])
    g, H, g_ok, h_ok, curv = loop._fd_model(v, J(0.0), fd, step, settings)
    assert bool(g_ok) and bool(h_ok)
    assert float(g[0]) == pytest.approx(2.0, rel=1e-9)
    assert float(H[0, 0]) == pytest.approx(40.0, rel=1e-6)
    g, H, g_ok, h_ok, curv = loop._fd_model(v, J(0.0) + 1.0, fd, step, settings)
    assert bool(g_ok) and not bool(h_ok) and float(g[0]) == pytest.approx(2.0, rel=1e-9)
    assert float(curv[0]) < 0
    # on a bound the stencil is one-sided (it gave no model there: a free parameter on its
    # bound ran the finite-difference mode to the cap, session 35): the gradient is the
    # one-sided difference; the curvature is not measured, which the model may skip only
    # where the gradient presses on the bound (the projected step holds it there)
    at_bound = jnp.asarray(settings.hi)
    g, H, g_ok, h_ok, curv = loop._fd_model(at_bound, J(0.0), fd, step, settings)
    assert bool(g_ok) and not bool(h_ok) and float(curv[0]) == 0.0
    assert float(g[0]) == pytest.approx((J(0.0) - J(-d)) / d, rel=1e-9)     # > 0: inward
    down = lambda s: 3.0 - 2.0 * s  # noqa: E731     (lower beyond the bound: presses on it)
    g, H, g_ok, h_ok, _ = loop._fd_model(at_bound, down(0.0), jnp.asarray([down(d), down(-d)]),
                                         step, settings)
    assert bool(g_ok) and bool(h_ok) and float(g[0]) == pytest.approx(-2.0, rel=1e-9)
    assert not bool(loop._fd_model(v, J(0.0), jnp.asarray([J(d), jnp.inf]), step,
                                   settings)[2])


def test_the_last_restart_switches_to_finite_difference_gradients():
    """The first restart (loop.MAX_RESTARTS) goes on from the exact derivatives; the last one
    starts the finite-difference stencil (loop.FD_STEPS): two probing iterations (one outer
    variable) that keep the timing, after which the kept gradient is the central difference
    of J* (the exact gradient of this LQ problem to O(d^2)) and the quasi-Newton matrix the
    inverse measured curvature; in that mode a further collapse stops NO_PROGRESS without
    another restart."""
    prob, data, layout, update, settings, opts, state = _started_loop()
    g_true, H_true = float(state.grad[0]), 1.0 / float(state.update.Hinv[0, 0])
    wrong = jnp.asarray([10.0 * abs(g_true) + 1.0])
    stuck = loop.accept(update, state, state.v, state.inner, wrong, jnp.eye(1),
                        jnp.asarray(False), settings)
    first = loop.outer_step(prob, layout, update, data, stuck, opts, settings)
    assert int(stuck.restarts) == 1 and not bool(first.fd_mode) and int(first.probe) == 0
    last = stuck._replace(restarts=jnp.asarray(loop.MAX_RESTARTS, jnp.int32))
    st = loop.outer_step(prob, layout, update, data, last, opts, settings)
    assert bool(st.fd_mode) and int(st.probe) == 1 and int(st.status) == RUNNING
    for k in (2, 0):
        st = loop.outer_step(prob, layout, update, data, st, opts, settings)    # the probes
        assert int(st.probe) == k
        np.testing.assert_array_equal(np.asarray(st.v), np.asarray(state.v))
    assert float(st.grad[0]) == pytest.approx(g_true, rel=1e-4)
    assert 1.0 / float(st.update.Hinv[0, 0]) == pytest.approx(H_true, rel=1e-3)
    collapsed = loop.accept(update, st, st.v, st.inner, wrong, jnp.eye(1), jnp.asarray(False),
                            settings)
    assert int(collapsed.status) == int(so.Status.NO_PROGRESS) and not bool(collapsed.refine)


def _last_probe(state, cost, offset, parabola):
    """``(state, inner)`` of the finite-difference mode's last probe (one outer variable) of
    a stencil at ``offset`` around a timing of cost ``cost``, the costs on ``parabola``."""
    st = state._replace(fd_mode=jnp.asarray(True), probe=jnp.asarray(2, jnp.int32),
                        cost=jnp.asarray(cost), fd=jnp.asarray([parabola(offset), jnp.inf]),
                        fd_step=jnp.asarray([offset]))
    return st, state.inner._replace(cost=jnp.asarray(parabola(-offset)))


def test_a_finite_difference_stencil_outside_the_parabola_is_solved_again_closer():
    """Where the stencil's parabola rises by more than FD_QUADRATIC |J| over one offset (a
    stiff J*: curvature 7.2e4 at J 0.0136, the session-34 hopper), its central difference
    is not used: the offset shrinks to the one whose rise is FD_QUADRATIC |J| (not below
    tol) and the stencil starts again; at that offset the model is taken and the kept
    gradient is the central difference there. A stencil inside its parabola is used as it
    is."""
    prob, data, layout, update, settings, opts, state = _started_loop()
    J0, g, h = 0.0136, 2e-3, 7.2e4
    parabola = lambda d: J0 + g * d + 0.5 * h * d * d + 4e5 * d ** 3 / 6  # noqa: E731
    tol = float(settings.tol)
    st, inner = _last_probe(state, J0, loop.FD_STEPS * tol, parabola)
    out = loop.accept(update, st, st.v, inner, state.grad, jnp.eye(1), jnp.asarray(False),
                      settings)
    fits = max(tol, np.sqrt(2 * loop.FD_QUADRATIC * J0 / h))
    assert int(out.status) == RUNNING and int(out.probe) == 1
    assert float(out.fd_step[0]) == pytest.approx(fits, rel=1e-3)
    assert float(out.grad[0]) == float(state.grad[0])       # the model was not used
    st, inner = _last_probe(out._replace(grad=state.grad), J0, float(out.fd_step[0]), parabola)
    used = loop.accept(update, st, st.v, inner, state.grad, jnp.eye(1), jnp.asarray(False),
                       settings)
    assert int(used.probe) == 0 and float(used.fd_step[0]) == float(out.fd_step[0])
    d = float(out.fd_step[0])
    assert float(used.grad[0]) == pytest.approx(g + 4e5 * d * d / 6, rel=1e-6)
    # the first stencil's central difference was 0.072 off: the error the shrink removes
    assert (parabola(loop.FD_STEPS * tol) - parabola(-loop.FD_STEPS * tol)) / (
        2 * loop.FD_STEPS * tol) - g == pytest.approx(4e5 * (loop.FD_STEPS * tol) ** 2 / 6)
    # a gentle J* (curvature 135 at J 5.8: the acrobot) keeps its offsets
    st, inner = _last_probe(state, 5.8, loop.FD_STEPS * tol,
                            lambda d: 5.8 - 2.0 * d + 67.5 * d * d)
    kept = loop.accept(update, st, st.v, inner, state.grad, jnp.eye(1), jnp.asarray(False),
                       settings)
    assert int(kept.probe) == 0 and float(kept.grad[0]) == pytest.approx(-2.0, rel=1e-9)


def test_finite_difference_mode_solves_its_inner_problems_with_the_state_space_regularization():
    """Before the last restart the inner solves keep the user's control-space
    regularization; in finite-difference mode (inner.FD_REGULARIZATION) they run with the
    state-space one instead, at the full tolerance, as traced numbers of the same compiled
    step (no new lowering of the outer step at the switch)."""
    prob, data, layout, update, settings, opts, state = _started_loop()
    _, before = loop._next_inner(update, layout, state, opts, settings)
    assert float(before.reg_control) == 1.0 and float(before.reg_state) == 0.0
    wrong = jnp.asarray([10.0 * abs(float(state.grad[0])) + 1.0])
    stuck = loop.accept(update, state, state.v, state.inner, wrong, jnp.eye(1),
                        jnp.asarray(False), settings)
    last = stuck._replace(restarts=jnp.asarray(loop.MAX_RESTARTS, jnp.int32))
    st = loop.outer_step(prob, layout, update, data, last, opts, settings)
    assert bool(st.fd_mode)
    lowered = []
    jax.monitoring.register_event_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    _, fd = loop._next_inner(update, layout, st, opts, settings)
    assert (float(fd.reg_control), float(fd.reg_state)) == inner.FD_REGULARIZATION
    assert float(fd.early_tol) == 0.0
    st2 = loop.outer_step(prob, layout, update, data, st, opts, settings)
    assert int(st2.probe) == 2 and np.isfinite(float(st2.fd[0]))
    assert not lowered, lowered
    own = opts._replace(reg_state=jnp.asarray(3.0))
    assert float(inner.fd_inner_options(own).reg_state) == 3.0


def _fall(x, u, p):
    return jnp.array([x[1], -9.81 + u[0]])


def _effort(x, u, p):
    return u @ u


def _on_floor(x, p):
    return 1e4 * x[0] ** 2


def _bounce(x, p):
    return x.at[1].set(-0.8 * x[1])


def _apex(x, p):
    return 1e4 * ((x[0] - p["H"]) ** 2 + x[1] ** 2)


def test_an_optimum_of_zero_cost_is_converged():
    """A ball dropped from 1 m, bounced with restitution 0.8 to its apex at 0.64 m: J* = 0
    at the closed-form durations sqrt(2/g) and 0.8 sqrt(2/g). The outer gradient test was
    relative to |J| (8.9e-23 there, the gradient 1.8e-8 of rounding): NO_PROGRESS at the
    exact optimum (session 36, a review). Its floor is now 1e-6 of the start's cost."""
    t1 = np.sqrt(2.0 / 9.81)
    for H in (0.64, 0.65):
        phases = [so.Phase(_fall, _effort, 20, 0.4), so.Phase(_fall, _effort, 20, 0.4)]
        prob = so.HybridProblem(phases, [so.Transition(_bounce, _on_floor)], _apex, 2, 1,
                                x0=np.array([1.0, 0.0]), params={"H": H}, integrator="rk4")
        sol = so.solve_spatiotemporal(prob, progress=False)
        assert sol.status == so.Status.CONVERGED, sol.message
        if H == 0.64:
            assert sol.cost < 1e-18
            np.testing.assert_allclose(sol.durations, [t1, 0.8 * t1], rtol=1e-6)


def _pend(x, u, p):
    return jnp.array([x[1], -9.81 * jnp.sin(x[0]) + u[0]])


def _pend_running(x, u, p):
    return p["s"] * (u @ u + 0.1 * x[1] ** 2)


def _pend_up(x, p):
    return p["s"] * 100.0 * ((x[0] - jnp.pi) ** 2 + x[1] ** 2)


def _pend_time(d, p):
    return p["s"] * jnp.sum(d)


def test_the_outer_loop_takes_the_same_path_at_every_scale_of_the_cost():
    """A pendulum swing-up with free T, its cost x 1e-6: the same outer and inner
    iterations and T*. The BFGS update's curvature test was absolute (s'y > 1e-12): at
    scales 1e-4 and 1e-8 it skipped updates and T* moved in the 5th digit (a review,
    session 36)."""
    sols = []
    for scale in (1.0, 1e-6):
        prob = so.HybridProblem([so.Phase(_pend, _pend_running, 40, 3.0)], [], _pend_up, 2, 1,
                                x0=np.zeros(2), params={"s": scale}, u_min=-4.0, u_max=4.0,
                                duration_cost=_pend_time, integrator="rk4")
        sols.append(so.solve_spatiotemporal(prob, u_init=np.array([0.5]), progress=False))
    a, b = sols
    assert a.status == b.status == so.Status.CONVERGED
    assert (a.iterations, a.info["outer_iterations"]) == (b.iterations, b.info["outer_iterations"])
    np.testing.assert_allclose(b.durations, a.durations, rtol=1e-9)
    np.testing.assert_allclose(b.cost, 1e-6 * a.cost, rtol=1e-9)
