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
    """hopper.md Sect. 2: D = 5.64, a = 1.365248 1/m, b = 0.044326, read off the code's
    Lambda(theta) (not recomputed from the parameters)."""
    L = np.asarray(hp.impact_matrix(0.0, P))
    a, b = -L[2, 0], 1.0 - L[0, 0]
    assert a == pytest.approx(1.365248, rel=1e-6)
    assert b == pytest.approx(0.044326, rel=1e-4)
    assert P.M * P.r0 / a == pytest.approx(5.64, rel=1e-6)  # D = M r0 / a
    assert L[2, 2] == pytest.approx(1 - a * P.r0) and L[4, 1] == 1.0 and L[3, 3] == 1.0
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
    # the fall: the failure condition, or a grazing touch-down of the falling robot (a
    # stance that lifts off at once: its lift-off guard starts at exactly 0, so the last
    # bits of the state decide; measured in session 27, when the parameters became an
    # argument of the simulator's compiled code instead of constants: 46 hops, then that)
    assert sim["failed"] and (sim["reason"] == "failure condition" or
                              sim["reason"].startswith("chattering: phase 1 ended 0 s")), \
        sim["reason"]
    # docs/findings.md: 47 hops (hopper.md, with its own failure rule and integrator: 48);
    # the gait is unstable (multiplier 1.161 per step), so allow the round-off of 2 steps
    assert abs(sim["cycles"] - 47) <= 2, sim["cycles"]
    # the documented failure mode: pitch divergence, then touch-downs with the leg behind
    td = [k for k, (_, j) in enumerate(sim["events"]) if j == 0]
    theta_td = sim["event_states"][td, 2]
    assert np.all(theta_td[:sim["cycles"] - 2] > 0) and theta_td[-1] <= 0


def _random_steps(seed, amp, width=0.3, length=60.0):
    edges = jnp.asarray(np.arange(width, length, width))
    heights = jnp.asarray(np.random.default_rng(seed).uniform(-amp, amp, edges.shape))
    return lambda xf: jnp.sum(jnp.where(xf > edges, heights, 0.0))


def test_chattering_on_random_step_terrain_is_a_failure_not_hops(gait):
    """Issue 14 item 11: over random steps, resets landed on the next guard and the old
    simulator reported one 'hop' per zero-length phase up to its event cap."""
    u = np.array([0.0, 0.0, gait["k_h"], gait["k_l"]])
    sim = H.run_cycles(lambda j, t, x: u, gait["x0"], t_end=30.0, control_dt=1e-2,
                       ground=_random_steps(0, 0.1))
    assert sim["failed"] and sim["reason"].startswith("chattering: phase"), sim["reason"]
    assert sim["t"][-1] < 30.0 and not sim["capped"]
    assert sim["phase_durations"][-1] < 1e-3 and np.all(sim["phase_durations"][:-1] >= 1e-3)
    # a hop is a real flight then a real stance ending in a lift-off
    assert sim["cycles"] == H.count_hops(sim) <= sum(j == 1 for _, j in sim["events"])
    assert sim["cycles"] < 10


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


def test_gait_resumed_compares_the_last_liftoffs_with_the_periodic_one():
    x_ref = np.arange(10.0)
    ev = [(0.4, 0), (0.5, 1)] * 4
    states = np.tile(x_ref, (8, 1))
    states[1::2][:1, 2] += 0.5                 # the first lift-off is far off the orbit
    sim = {"events": ev, "event_states": states, "failed": False,
           "phase_durations": np.full(8, 0.1)}
    assert H.gait_resumed(sim, x_ref) and H.count_hops(sim) == 4
    states[-1, 6] += 0.03                      # the last lift-off is off by 0.03 m/s
    assert not H.gait_resumed(sim, x_ref)
    states[-1, 0] += 100.0                     # x_com is not part of the gait
    states[-1, 6] -= 0.03
    assert H.gait_resumed(sim, x_ref) and not H.gait_resumed({**sim, "failed": True}, x_ref)
    sim["phase_durations"][3] = 1e-5           # a chattering stance is not a hop
    assert H.count_hops(sim) == 3


def test_no_periodic_gait_is_an_error_not_a_degenerate_orbit():
    """Through theta0 = 0.6 rad the solve lands on an orbit whose stance lasts 1e-9 s
    (residuals 5e-16): it was returned as the gait."""
    from stiffopt.problems import hopping as hop
    with pytest.raises(ValueError, match="no periodic gait"):
        hop.passive_gait(theta0=0.6)
    with pytest.raises(ValueError, match="k_l"):
        hop.passive_gait(k_l=-5.0)
