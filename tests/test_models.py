"""MACCEPA (eqs. 34-40) and brachiator (eq. 33, 42-43) model facts."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from stiffopt.models import brachiator as br
from stiffopt.models import maccepa as mc

A = mc.MaccepaParams()
P = br.BrachiatorParams()


@pytest.mark.parametrize("q, qm1, qm2", [(0.3, -0.2, 0.5), (-1.0, 0.4, 1.2), (0.05, 0.0, 0.0)])
def test_maccepa_stiffness_is_minus_dtau_dq(q, qm1, qm2):
    eps = 1e-6
    fd = -(mc.joint_torque(q + eps, qm1, qm2, A) - mc.joint_torque(q - eps, qm1, qm2, A)) / (2 * eps)
    assert float(mc.joint_stiffness(q, qm1, qm2, A)) == pytest.approx(float(fd), rel=1e-6, abs=1e-9)


def test_maccepa_torque_formula_and_linearized_stiffness():
    q, qm1, qm2 = 0.2, 0.5, 0.7
    gam = np.sqrt(A.B ** 2 + A.C ** 2 - 2 * A.B * A.C * np.cos(qm1 - q))
    F = A.kappa * (gam + A.rd * qm2 - (A.C - A.B))
    assert float(mc.spring_tension(q, qm1, qm2, A)) == pytest.approx(F, rel=1e-12)
    assert float(mc.joint_torque(q, qm1, qm2, A)) == pytest.approx(
        A.B * A.C * np.sin(qm1 - q) / gam * F, rel=1e-12)
    # eq. 40 (corrected, see maccepa.linearized_stiffness): k ~ BC F / (C - B)
    F0 = mc.spring_tension(0.0, 1e-4, 1.0, A)
    k0 = mc.joint_stiffness(0.0, 1e-4, 1.0, A)
    assert float(k0) == pytest.approx(float(mc.linearized_stiffness(F0, A)), rel=1e-3)


def test_equations_of_motion_match_the_lagrangian():
    """M(q), C(q, dq) dq and G(q) against a Lagrangian built independently of the model:
    kinetic energy from the point masses' velocities (autodiff Jacobians of the COM
    positions) and the links' inertias, potential from the COM heights."""
    def coms(q):
        c1 = P.lc1 * jnp.array([jnp.sin(q[0]), -jnp.cos(q[0])])
        c2 = P.l1 * jnp.array([jnp.sin(q[0]), -jnp.cos(q[0])]) \
            + P.lc2 * jnp.array([jnp.sin(q[0] + q[1]), -jnp.cos(q[0] + q[1])])
        return c1, c2

    def lagrangian(q, dq):
        v1, v2 = (jax.jacfwd(lambda qq, i=i: coms(qq)[i])(q) @ dq for i in (0, 1))
        kin = 0.5 * (P.m1 * v1 @ v1 + P.m2 * v2 @ v2 + P.I1 * dq[0] ** 2
                     + P.I2 * (dq[0] + dq[1]) ** 2)
        c1, c2 = coms(q)
        return kin - P.g * (P.m1 * c1[1] + P.m2 * c2[1])

    rng = np.random.default_rng(0)
    for _ in range(5):
        q, dq = jnp.asarray(rng.normal(size=2)), jnp.asarray(rng.normal(size=2))
        M = jax.hessian(lagrangian, argnums=1)(q, dq)
        rest = jax.jacfwd(jax.grad(lagrangian, argnums=1), argnums=0)(q, dq) @ dq \
            - jax.grad(lagrangian, argnums=0)(q, dq)
        np.testing.assert_allclose(br.mass_matrix(q, P), M, rtol=1e-12)
        np.testing.assert_allclose(br.coriolis_times_qdot(q, dq, P) + br.gravity(q, P), rest,
                                   rtol=1e-10, atol=1e-12)
    # by hand, elbow straight (q2 = 0): M11 = I1 + I2 + m1 lc1^2 + m2 (l1 + lc2)^2
    m11 = P.I1 + P.I2 + P.m1 * P.lc1 ** 2 + P.m2 * (P.l1 + P.lc2) ** 2
    m12 = P.I2 + P.m2 * P.lc2 * (P.l1 + P.lc2)
    np.testing.assert_allclose(br.mass_matrix(jnp.array([0.3, 0.0]), P),
                               [[m11, m12], [m12, P.I2 + P.m2 * P.lc2 ** 2]], rtol=1e-14)


def test_unactuated_frictionless_robot_conserves_energy():
    p = P._replace(d1=0.0, d2=0.0)
    a = A._replace(kappa=0.0)
    f = jax.jit(lambda x: br.dynamics(x, jnp.zeros(2), p, a))
    x0 = np.array([0.8, -1.0, 0.5, 2.0, 0, 0, 0, 0])
    r = solve_ivp(lambda t, x: np.asarray(f(x)), (0, 3.0), x0, method="DOP853", rtol=1e-12,
                  atol=1e-12)
    E = [float(br.energy(r.y[:, i], p)) for i in range(r.y.shape[1])]
    assert max(abs(e - E[0]) for e in E) < 1e-8 * max(1.0, abs(E[0]))
    # with friction, energy decreases monotonically (to solver accuracy)
    f2 = jax.jit(lambda x: br.dynamics(x, jnp.zeros(2), P, a))
    r2 = solve_ivp(lambda t, x: np.asarray(f2(x)), (0, 3.0), x0, method="DOP853", rtol=1e-12,
                   atol=1e-12, t_eval=np.linspace(0, 3, 50))
    E2 = np.array([float(br.energy(r2.y[:, i], P)) for i in range(50)])
    assert np.all(np.diff(E2) < 1e-9)


@pytest.mark.parametrize("d", [0.35, 0.42, 0.6])
def test_initial_posture_holds_both_bars(d):
    x0 = br.initial_state(d, P, A)
    y = np.asarray(br.gripper(jnp.asarray(x0), P))
    np.testing.assert_allclose(y, [-d, 0.0, 0.0, 0.0], atol=1e-12)
    e = np.asarray(br.elbow(jnp.asarray(x0), P))
    assert e[1] < 0 and e[0] == pytest.approx(-d / 2, abs=1e-12)
    assert x0[4] == pytest.approx(max(x0[1], -np.pi / 2))
    if d == 0.42:
        assert x0[1] == pytest.approx(-2.19, abs=0.01)  # the value the issue quotes


def test_handhold_reset_jacobian_is_gamma_of_eq_43():
    x = jnp.asarray(np.random.default_rng(1).normal(size=8))
    G = jax.jacfwd(br.handhold_reset)(x)
    np.testing.assert_array_equal(np.asarray(G)[[0, 1, 4, 5, 6, 7]],
                                  br.HANDHOLD_GAMMA[[0, 1, 4, 5, 6, 7]])
    assert np.all(np.asarray(G)[2:4] == 0)  # Gamma_2 = 0: velocities reset
    np.testing.assert_allclose(br.handhold_reset(x) - G @ x,
                               [-np.pi, 0, 0, 0, 0, 0, 0, 0], atol=1e-12)


def test_handhold_reset_moves_pivot_to_gripper_and_flipped_model_is_the_same_robot():
    d = 0.42
    x = jnp.asarray(br.initial_state(d, P, A))  # gripper on the bar at (-d, 0)
    xp = br.handhold_reset(x)
    Pf = br.flipped(P)
    # new frame: pivot at the old gripper; the old pivot is now the free gripper at +d
    y = np.asarray(br.gripper(xp, Pf))
    np.testing.assert_allclose(y[:2], [d, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.asarray(br.elbow(xp, Pf)) - [d, 0.0],
                               np.asarray(br.elbow(x, P)), atol=1e-12)
    # same potential energy for the same physical configuration (bars at equal height)
    assert float(br.energy(xp, Pf)) == pytest.approx(float(br.energy(x, P)), rel=1e-12)


def test_non_physical_parameters_are_refused_by_name():
    """Negative masses and spring constants, a NaN inertia, a fixed stiffness command
    outside the servo's range and a bar out of reach were all accepted by the Python API
    (the TOML path checked some of them)."""
    from stiffopt.models import brachiator as br, hopper as hp, maccepa as mc
    from stiffopt.problems import brachiation as bx, hopping as hop
    for kw, match in ((dict(robot=br.BrachiatorParams(m1=-1.0)), "robot.m1"),
                      (dict(robot=br.BrachiatorParams(I1=float("nan"))), "robot.I1"),
                      (dict(act=mc.MaccepaParams(kappa=-771.0)), "act.kappa"),
                      (dict(act=mc.MaccepaParams(C=0.02)), "act.C"),
                      (dict(act=mc.MaccepaParams(u2_min=1.0, u2_max=0.5)), "act.u2_min"),
                      (dict(d_target=float("nan")), "d_target"),
                      (dict(d_target=-5.0), "d_target"),
                      (dict(fixed_stiffness=True, u2=5.0), "u2")):
        with pytest.raises(ValueError, match=match):
            bx.swing_problem(N=10, **kw)
    with pytest.raises(ValueError, match="hop.M"):
        hop.cycle_problem(p=hp.HopperParams(M=-11.0))
