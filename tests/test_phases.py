"""The phase models and the one rollout (stiffopt.phases): the closed-loop rollout against an
independent step-by-step loop, the law in NumPy and JAX, the gaps of multiple shooting
(closed exactly by a full step, a fraction 1 - alpha left by a partial one), and that the
Monte-Carlo rollouts do not recompile when only numbers change."""
import jax
import jax.numpy as jnp
import numpy as np

import stiffopt as so
from stiffopt import montecarlo, phases

import lq


def _problem(seed=0, **kw):
    rng = np.random.default_rng(seed)
    return lq.switched_problem(lq.random_params(rng, 3, 2), rng.normal(size=3), N=(6, 5),
                               u_min=-0.8, u_max=0.9, **kw)


def _loop(prob, data, xs_ref, us, l, L, alpha):
    """The closed-loop rollout written out node by node (independent of rollout_phases)."""
    p = data.params
    x = np.asarray(data.x0)
    out_x, out_u = [], []
    for j, ph in enumerate(prob.phases):
        if j > 0:
            x = np.asarray(lq.reset(x, p))
        dt = float(data.durations[j]) / ph.num_steps
        xj, uj = [x], []
        for k in range(ph.num_steps):
            u = np.clip(us[j][k] + alpha * l[j][k] + L[j][k] @ (x - xs_ref[j][k]), -0.8, 0.9)
            x = x + dt * np.asarray(ph.dynamics(x, u, p))
            xj.append(x)
            uj.append(u)
        out_x.append(np.array(xj))
        out_u.append(np.array(uj))
    return out_x, out_u


def test_closed_loop_rollout_matches_a_plain_loop():
    prob = _problem()
    data = prob.data()
    rng = np.random.default_rng(1)
    us = tuple(rng.normal(size=(N, 2)) for N in prob.num_steps)
    xs_ref = tuple(rng.normal(size=(N + 1, 3)) for N in prob.num_steps)
    l = tuple(rng.normal(size=(N, 2)) for N in prob.num_steps)
    L = tuple(0.3 * rng.normal(size=(N, 2, 3)) for N in prob.num_steps)
    xs, un, cost = phases.forward_pass(prob, data, xs_ref, us, l, L, 0.5)
    ref_x, ref_u = _loop(prob, data, xs_ref, us, l, L, 0.5)
    for a, b in zip(xs + un, ref_x + ref_u):
        np.testing.assert_allclose(np.asarray(a), b, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(float(cost), float(so.trajectory_cost(prob, data, xs, un).total))
    # the open-loop rollout is the same loop without a law
    inside = tuple(np.clip(u, -0.8, 0.9) for u in us)
    open_x = so.rollout(prob, data, inside)
    zero_L = tuple(np.zeros_like(a) for a in L)
    for a, b in zip(open_x, _loop(prob, data, xs_ref, inside, l, zero_L, 0.0)[0]):
        np.testing.assert_allclose(np.asarray(a), b, rtol=1e-12, atol=1e-12)
    for g in phases.gaps_of(phases.phase_models(prob, data), data.x0, open_x, inside):
        np.testing.assert_allclose(np.asarray(g), 0.0, atol=1e-12)   # a rollout: no gaps


def test_feedback_law_numpy_and_jax_agree():
    rng = np.random.default_rng(2)
    u, x, xr, L, l = rng.normal(size=2), rng.normal(size=3), rng.normal(size=3), \
        rng.normal(size=(2, 3)), rng.normal(size=2)
    lo, hi = np.array([-0.5, -0.2]), np.array([0.3, 0.4])
    a = phases.feedback_law(u, xr, L, x, lo, hi, l=l, alpha=0.25)
    b = jax.jit(lambda *z: phases.feedback_law(*z[:4], lo, hi, l=z[4], alpha=0.25))(
        u, xr, L, x, l)
    assert isinstance(a, np.ndarray)
    np.testing.assert_allclose(a, np.clip(u + 0.25 * l + L @ (x - xr), lo, hi), rtol=1e-15)
    np.testing.assert_allclose(np.asarray(b), a, rtol=1e-15)
    np.testing.assert_array_equal(phases.feedback_law(u, xr, L, x), u + L @ (x - xr))


def test_gaps_close_by_the_step_fraction():
    """With gaps, a step alpha leaves (1 - alpha) of each gap open; alpha = 1 closes every
    gap (the initial one, those inside the phases and the one at the reset) exactly."""
    prob = _problem()
    data = prob.data()
    rng = np.random.default_rng(3)
    us = tuple(np.clip(0.3 * rng.normal(size=(N, 2)), -0.8, 0.9) for N in prob.num_steps)
    xs = tuple(rng.normal(size=(N + 1, 3)) for N in prob.num_steps)
    models = phases.phase_models(prob, data)
    gaps = phases.gaps_of(models, data.x0, xs, us)
    assert all(np.all(np.abs(np.asarray(g)) > 0) for g in gaps)
    zeros_l = tuple(jnp.zeros_like(u) for u in us)
    zeros_L = tuple(jnp.zeros(u.shape + (3,)) for u in us)
    for alpha in (0.0, 0.5, 1.0):
        xn, un, cost, new_gaps = phases.forward_pass(prob, data, xs, us, zeros_l, zeros_L,
                                                     alpha, gaps)
        for g_new, g in zip(new_gaps, gaps):
            np.testing.assert_allclose(np.asarray(g_new), (1 - alpha) * np.asarray(g),
                                       rtol=1e-9, atol=1e-12)
        # the gaps returned are those of the new trajectory
        for a, b in zip(phases.gaps_of(models, data.x0, xn, un), new_gaps):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
        if alpha == 0.0:     # the nodes themselves
            for a, b in zip(xn, xs):
                np.testing.assert_allclose(np.asarray(a), b, atol=1e-12)
    assert all(np.all(np.asarray(g) == 0.0) for g in new_gaps)          # exactly
    for a, b in zip(xn, so.rollout(prob, data, un)):                     # a rollout again
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_monte_carlo_rollouts_do_not_recompile():
    prob = _problem(integrator="rk4")
    sol = so.solve(prob, options=so.ILQROptions(max_iter=3))
    batch = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (2,) + a.shape),
                                   prob.data().params)
    montecarlo.perturbed_rollouts(prob, sol, batch, feedback=True)
    before = montecarlo._rollouts._cache_size()
    scaled = jax.tree_util.tree_map(lambda a: 1.01 * a, batch)
    montecarlo.perturbed_rollouts(prob, sol, scaled, feedback=False)
    montecarlo.perturbed_rollouts(prob.replace(x0=np.ones(3)), sol, scaled, feedback=True)
    assert montecarlo._rollouts._cache_size() == before
