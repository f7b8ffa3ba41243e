"""Hopper model facts (paper Sect. 6, shared/models/hopper.md), checked independently."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from stiffopt.experiments import hopping as H
from stiffopt.models import hopper as hp

P = hp.HopperParams()


def random_preimpact(rng):
    th = rng.uniform(0.02, 0.3)
    return jnp.array([rng.normal(), P.r0 * np.cos(th), th, rng.normal() * 0.1, P.r0,
                      rng.uniform(1, 3), -rng.uniform(1, 3), rng.normal() * 3, rng.normal(), 0.0])


def test_impact_energy_loss_momentum_and_toe_stop():
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = random_preimpact(rng)
        xp = hp.touchdown_reset(x, P)
        dE = hp.energy(x, P) - hp.energy(xp, P)
        assert float(dE) == pytest.approx(0.5 * float(hp.effective_mass(P)) * float(hp.mu(x, P)) ** 2,
                                          rel=1e-10, abs=1e-12)
        assert float(dE) >= 0
        assert float(hp.contact_angular_momentum(xp, P)) == pytest.approx(
            float(hp.contact_angular_momentum(x, P)), abs=1e-12)
        # the toe does not move after the impact: d/dt of the foot position is 0
        vfoot = jax.jacfwd(hp.foot)(xp)[:, :5] @ xp[5:]
        np.testing.assert_allclose(vfoot, 0.0, atol=1e-12)
        np.testing.assert_array_equal(xp[:5], x[:5])
    # mu = 0: no loss, only the leg rate is set
    x = random_preimpact(rng)
    x = x.at[7].set(-(x[5] * jnp.cos(x[2]) + x[6] * jnp.sin(x[2])) / P.r0)
    assert abs(float(hp.mu(x, P))) < 1e-12
    assert float(hp.energy(hp.touchdown_reset(x, P), P)) == pytest.approx(float(hp.energy(x, P)),
                                                                         rel=1e-13)


def test_numbers_of_the_impact_map_match_hopper_md():
    D = P.Jl + P.M * P.r0 ** 2
    assert D == pytest.approx(5.64)
    assert float(hp.effective_mass(P)) == pytest.approx(0.487589, rel=1e-5)


def test_stance_equations_match_a_lagrangian_with_pinned_toe():
    def lag(q, dq, u):  # q = (theta, phi, r); toe at the origin
        th, ph, r = q
        kin = 0.5 * P.M * (dq[2] ** 2 + r ** 2 * dq[0] ** 2) + 0.5 * P.Jl * dq[0] ** 2 \
            + 0.5 * P.Jb * dq[1] ** 2
        pot = P.M * P.g * r * jnp.cos(th) + 0.5 * u[2] * (ph - th) ** 2 + 0.5 * u[3] * (r - P.r0) ** 2
        return kin - pot

    rng = np.random.default_rng(1)
    for _ in range(5):
        q = jnp.array([rng.normal() * 0.2, rng.normal() * 0.2, 0.65])
        dq = jnp.asarray(rng.normal(size=3))
        u = jnp.array([rng.normal(), rng.normal(), 40.0, 20000.0])
        Mq = jax.hessian(lag, argnums=1)(q, dq, u)
        rhs = jax.grad(lag, argnums=0)(q, dq, u) - jax.jacfwd(jax.grad(lag, argnums=1), argnums=0)(
            q, dq, u) @ dq + jnp.array([-u[0], u[0], u[1]])  # non-spring parts of the VSA
        ddq = jnp.linalg.solve(Mq, rhs)
        x = jnp.array([-q[2] * jnp.sin(q[0]), q[2] * jnp.cos(q[0]), q[0], q[1], q[2],
                       0.0, 0.0, dq[0], dq[1], dq[2]])
        f = hp.stance_dynamics(x, u, P)
        np.testing.assert_allclose(f[7:], ddq, rtol=1e-10, atol=1e-10)


def test_passive_stance_conserves_energy_and_keeps_the_toe_fixed():
    u = jnp.array([0.0, 0.0, 38.0, 20448.6])
    f = jax.jit(lambda x: hp.stance_dynamics(x, u, P))
    x0 = np.asarray(hp.touchdown_reset(random_preimpact(np.random.default_rng(2)), P))
    r = solve_ivp(lambda t, x: np.asarray(f(x)), (0, 0.05), x0, method="DOP853", rtol=1e-12,
                  atol=1e-12, dense_output=True)
    for t in np.linspace(0, 0.05, 6):
        x = r.sol(t)
        assert float(hp.energy(x, P, u, "stance")) == pytest.approx(
            float(hp.energy(x0, P, u, "stance")), rel=1e-9)
        np.testing.assert_allclose(hp.foot(x), hp.foot(x0), atol=1e-9)


@pytest.fixture(scope="module")
def gait():
    return H.passive_gait()


def test_passive_gait_is_periodic_and_matches_hopper_md(gait):
    assert gait["residual"] < 1e-10
    assert gait["k_h"] == pytest.approx(38.040, rel=1e-4)
    assert gait["T1"] == pytest.approx(0.4100, abs=2e-4)
    assert gait["T_stance"] == pytest.approx(0.0750, abs=2e-4)
    assert abs(gait["mu_touchdown"]) < 1e-9
    np.testing.assert_allclose(gait["x_after_cycle"][1:], gait["x0"][1:], atol=1e-9)
    assert gait["x_after_cycle"][0] == pytest.approx(0.9663, abs=1e-3)  # stride


def test_passive_robot_runs_several_steps_then_falls(gait):
    x0 = np.round(gait["x0"], 4)  # a slightly inexact initial condition
    pol = lambda j, t, x: np.array([0.0, 0.0, gait["k_h"], gait["k_l"]])  # noqa: E731
    sim = H.run_cycles(pol, x0, t_end=200.0, control_dt=0.1)
    assert sim["failed"]
    assert 5 <= sim["cycles"] <= 200


def test_quick_cycle_optimization_runs_20_hops_event_based(gait):
    import stiffopt as so
    prob = H.cycle_problem(gait)
    u0 = np.array([0.0, 0.0, gait["k_h"], gait["k_l"]])
    sol = so.solve(prob, u0, options=H.SOLVER_OPTIONS)  # fixed times: the quick setting
    assert sol.status == so.Status.CONVERGED
    # the touch-down via-point holds: foot on the ground and (almost) no impact loss
    x_td = sol.x[0][-1]
    assert abs(float(hp.foot(jnp.asarray(x_td))[1])) < 5e-3
    sim = H.run_cycles(H.policy_of(sol), gait["x0"], t_end=10.5)
    assert not sim["failed"], sim["reason"]
    assert sim["cycles"] >= 20
