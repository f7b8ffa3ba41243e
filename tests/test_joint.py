"""Joint temporal optimization (``TemporalOptions(method="joint")``, stiffopt.temporal.joint):
analytic optimal durations, the time-scaled problem against the original, the exactness of
its local model along the free parameters, and cross-checks against Algorithm 1's loop."""
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt import ilqr, phases, solver
from stiffopt.hybrid import batch_data
from stiffopt.riccati import backward_pass
from stiffopt.temporal import TemporalOptions, solve_spatiotemporal
from stiffopt.temporal.joint import scaled_data, time_scaled

from test_temporal import T_star, one_phase, two_phase

JOINT = TemporalOptions(method="joint")


def test_single_phase_reaches_analytic_optimal_duration():
    sol = solve_spatiotemporal(one_phase(), temporal=JOINT)
    assert sol.status == so.Status.CONVERGED
    assert sol.final_time == pytest.approx(T_star(1.0, 1.0), rel=5e-3)
    assert sol.cost == pytest.approx(12 / T_star(1, 1) ** 3 + T_star(1, 1), rel=1e-3)
    assert sol.beta[0] == pytest.approx(2.0 / sol.final_time, rel=1e-12)
    # the same optimum as Algorithm 1's outer loop on the same discretization
    outer = solve_spatiotemporal(one_phase(), temporal=TemporalOptions(tol=1e-8))
    assert sol.cost == pytest.approx(outer.cost, rel=1e-8)
    assert sol.final_time == pytest.approx(outer.final_time, rel=1e-5)


def test_two_phase_switching_instant_and_held_phase():
    prob = two_phase()
    sol = solve_spatiotemporal(prob, temporal=JOINT)
    T1, T2 = T_star(1.0, 1.0), T_star(0.5, 1.0)
    assert sol.status == so.Status.CONVERGED
    assert sol.switching_times[0] == pytest.approx(T1, rel=5e-3)
    assert sol.final_time == pytest.approx(T1 + T2, rel=5e-3)
    held = solve_spatiotemporal(prob, temporal=TemporalOptions(method="joint", free=[False, True]))
    assert held.durations[0] == 2.0
    assert held.durations[1] == pytest.approx(T2, rel=5e-3)


def test_bounds_hold_and_are_reported_active():
    # T* = 2.45 s lies above the bound: the duration ends on it, the controls optimal there
    prob = one_phase(N=60)
    t = TemporalOptions(method="joint", duration_bounds=(0.5, 2.2))
    sol = solve_spatiotemporal(prob, temporal=t)
    assert sol.status == so.Status.CONVERGED
    assert sol.final_time == pytest.approx(2.2, rel=1e-12)
    fixed = so.solve(prob, durations=[2.2])
    assert sol.cost == pytest.approx(fixed.cost, rel=1e-7)


def test_time_scaled_rollout_is_the_original_one():
    prob = two_phase(N=(20, 15))
    aug = time_scaled(prob, (0, 1))
    assert time_scaled(prob, (0, 1)) is aug          # cached: the same compiled code
    rng = np.random.default_rng(3)
    us = tuple(jnp.asarray(rng.normal(size=(N, 1))) for N in (20, 15))
    d = prob.data(durations=[1.7, 0.6])
    ad = scaled_data(prob, d, -jnp.inf * jnp.ones(2), jnp.inf * jnp.ones(2))
    xs = so.rollout(prob, d, us)
    zs = so.rollout(aug, ad, us)
    for x, z in zip(xs, zs):
        np.testing.assert_allclose(np.asarray(z[:, :2]), np.asarray(x), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(z[:, 2:]), np.log([[1.7, 0.6]] * len(z)),
                                   rtol=1e-14)
    assert float(so.total_cost(aug, ad, us)) == pytest.approx(
        float(so.total_cost(prob, d, us)), rel=1e-12)


def _linear_problem():
    """x' = exp(theta) (A x + B u): linear in x, so the model along theta is exact."""
    A = jnp.array([[0.0, 1.0], [-2.0, -0.3]])
    B = jnp.array([0.0, 1.0])

    def f(z, u, p):
        return jnp.concatenate([jnp.exp(z[2]) * (A @ z[:2] + B * u[0]), jnp.zeros(1)])

    def h(z, u, p):
        return jnp.exp(z[2]) * (z[:2] @ z[:2] + 0.1 * u @ u)

    def phi(z, p):
        return 10.0 * ((z[0] - 1.0) ** 2 + z[1] ** 2) + z[2] ** 2
    return so.HybridProblem([so.Phase(f, h, 25, 1.0)], [], phi, 3, 1,
                            x0=np.array([0.3, -0.2, 0.4]), integrator="rk4", free_initial=(2,))


def test_costates_are_the_gradient_of_the_cost():
    prob = _linear_problem()
    data = prob.data()
    us = (jnp.asarray(np.random.default_rng(0).normal(size=(25, 1))),)
    xs = so.rollout(prob, data, us)
    d = phases.derivatives(prob, data, xs, us)
    lam = phases.costates(prob, d)[0][0]                       # dJ/dx_1
    lam0 = d.lx[0][0] + d.A[0][0].T @ lam                       # dJ/dx_0
    g = jax.grad(lambda x0: so.total_cost(prob, data._replace(x0=x0), us))(data.x0)
    np.testing.assert_allclose(np.asarray(lam0), np.asarray(g), rtol=1e-10)


def test_curvature_along_the_free_parameter_is_exact():
    # with the controls boxed in at 0 (u_min = u_max) no control moves (K = 0): the pass's
    # value function at the first node is J's own, and with dynamics linear in x its theta
    # curvature must equal the Hessian of J(theta) by autodiff
    prob = _linear_problem()
    data = prob.data()._replace(u_min=jnp.array([0.0]), u_max=jnp.array([0.0]))
    us = (jnp.zeros((25, 1)),)
    xs = so.rollout(prob, data, us)
    d = phases.derivatives(prob, data, xs, us)
    l0 = (jnp.zeros((25, 1)), ilqr.FreeStep(jnp.zeros(1), jnp.asarray(0.0)))
    Vx, Vxx = backward_pass(prob, data, d, us, l0, 0.0, return_value=True)[-2:]

    def J(theta):
        return so.total_cost(prob, data._replace(x0=data.x0.at[2].set(theta)), us)
    hess = float(jax.hessian(J)(data.x0[2]))
    assert float(Vx[2]) == pytest.approx(float(jax.grad(J)(data.x0[2])), rel=1e-10)
    assert float(Vxx[2, 2]) == pytest.approx(hess, rel=1e-9)
    # iLQR's Gauss-Newton model (the cost's second derivatives only) is not
    gn = d._replace(lxx=phases.quadratize(prob, data, xs, us)[2])
    Vgn = backward_pass(prob, data, gn, us, l0, 0.0, return_value=True)[-1]
    assert abs(float(Vgn[2, 2]) - hess) > 1e-2 * abs(hess)


def test_joint_solve_compiles_once_for_new_numbers():
    prob = one_phase(N=35)     # a structure no other test compiles
    solve_spatiotemporal(prob, temporal=JOINT)
    before = solver.jit_chunk._cache_size()
    p2 = dict(prob.params, w=2.0, D=jnp.array([1.3]))
    sol = solve_spatiotemporal(prob.replace(params=p2, x0=np.array([0.1, 0.0])), durations=[1.5],
                               temporal=TemporalOptions(method="joint",
                                                        duration_bounds=(0.3, 6.0)))
    assert solver.jit_chunk._cache_size() == before
    assert sol.final_time == pytest.approx((36 * 1.2 ** 2 / 2.0) ** 0.25, rel=5e-3)


def test_joint_refuses_what_it_cannot_do():
    prob = one_phase(N=10)
    with pytest.raises(ValueError, match="joint"):
        solve_spatiotemporal(prob, temporal=TemporalOptions(method="joint", free_params=("w",)))
    with pytest.raises(ValueError, match="free_initial"):
        prob.replace(free_initial=(5,))
    with pytest.raises(ValueError, match="joint"):      # never the outer loop in its place
        so.solve_spatiotemporal_batch(prob, batch_data(prob.data(), 2),
                                      (np.zeros((2, 10, 1)),), temporal=JOINT)


def test_hybrid_suite_problem_matches_the_outer_loop():
    # the bounce of the suite: two phases, an impact reset and a via point
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from suite import problems
    sp = problems.bounce(N=20)
    prob = sp.stiffopt_problem()
    joint = solve_spatiotemporal(prob, sp.guess, temporal=JOINT)
    outer = solve_spatiotemporal(prob, sp.guess)
    assert joint.status == outer.status == so.Status.CONVERGED
    assert joint.cost == pytest.approx(outer.cost, rel=1e-6)
    np.testing.assert_allclose(joint.durations, outer.durations, rtol=1e-4)


def test_a_free_initial_state_of_an_lq_problem_is_found_in_one_step():
    # a double integrator that may start anywhere (its position a free first-state
    # component) reaches x = 1 at rest: the problem stays LQ, so one Newton step of the
    # joint pass is its optimum, the start at the target and no control effort; boxed to
    # [0, 0.5], the start ends on the bound
    def f(x, u, p):
        return jnp.array([x[1], u[0]])

    def h(x, u, p):
        return u @ u + 0.1 * (x @ x)

    def phi(x, p):
        return 100.0 * ((x[0] - 1.0) ** 2 + x[1] ** 2)
    prob = so.HybridProblem([so.Phase(f, h, 30, 2.0)], [], phi, 2, 1, x0=np.zeros(2),
                            integrator="rk4", free_initial=(0,))
    sol = so.solve(prob)
    assert sol.status == so.Status.CONVERGED and sol.iterations <= 3
    start = float(sol.x[0][0][0])
    # the exact optimum of the quadratic in (x0, u): stationary in both
    data = prob.data()

    def J(z):
        us = (z[1:].reshape(30, 1),)
        return so.total_cost(prob, data._replace(x0=jnp.array([z[0], 0.0])), us)
    z = jnp.concatenate([jnp.array([start]), jnp.asarray(sol.u[0]).ravel()])
    assert np.abs(np.asarray(jax.grad(J)(z))).max() < 1e-6
    d = prob.data()._replace(free_lo=jnp.array([0.0]), free_hi=jnp.array([0.5]))
    from stiffopt.ilqr import ILQROptions, jit_init, jit_step
    from stiffopt.solver import initial_controls, traced_options
    opts = traced_options(ILQROptions())
    st = jit_init(prob, d, initial_controls(prob, None), opts)
    for _ in range(10):
        st = jit_step(prob, d, st, opts)
    assert float(st.xs[0][0][0]) == pytest.approx(0.5, abs=1e-12)
    assert int(st.status) == int(so.Status.CONVERGED)
