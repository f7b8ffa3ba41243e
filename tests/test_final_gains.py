"""The feedback gains of a finished solve (Algorithm 1's output) where its unregularized
pass is not positive definite: a new user's throwing arm (session 37) got gains of 1e-7
where they are of order 1, so its "feedback law" was the open-loop plan, silently. The
pass at mu = 0 fails there, and the relative unit of the next mu was measured on that
failed pass (its steps at the identity: 3.7e13 at N 60/50), so mu jumped to 3.7e10; the
gains now grow mu from the solve's own last regularization."""
import jax.numpy as jnp
import numpy as np

import stiffopt as so

P = {"l1": 0.5, "l2": 0.5, "m1": 2.0, "m2": 1.5, "mb": 0.3, "g": 9.81, "k0": 5.0,
     "k1": 60.0, "d": 0.3, "H": 1.2, "D": 3.0, "Qland": 1e3, "Qrest": 10.0, "r": 1e-2,
     "w": 0.1}


def _elbow(x, u, p):
    """A variable-stiffness elbow: stiffness k0 + k1 s, s = u[2] in [0, 1]."""
    return (p["k0"] + p["k1"] * u[2]) * (u[1] - x[1]) - p["d"] * x[3]


def _arm(mb):
    def f(x, u, p):
        q2, w1, w2 = x[1], x[2], x[3]
        l1, l2, m1, g = p["l1"], p["l2"], p["m1"], p["g"]
        m2 = p["m2"] + mb
        c2 = (p["m2"] * l2 / 2 + mb * l2) / m2
        I2 = p["m2"] * l2 ** 2 / 12 + p["m2"] * (l2 / 2 - c2) ** 2 + mb * (l2 - c2) ** 2
        M11 = m1 * l1 ** 2 / 3 + I2 + m2 * (l1 ** 2 + c2 ** 2 + 2 * l1 * c2 * jnp.cos(q2))
        M12 = I2 + m2 * (c2 ** 2 + l1 * c2 * jnp.cos(q2))
        h = m2 * l1 * c2 * jnp.sin(q2)
        G = jnp.array([(m1 * l1 / 2 + m2 * l1) * g * jnp.cos(x[0])
                       + m2 * c2 * g * jnp.cos(x[0] + q2), m2 * c2 * g * jnp.cos(x[0] + q2)])
        M = jnp.array([[M11, M12], [M12, I2 + m2 * c2 ** 2]])
        tau = jnp.array([u[0], _elbow(x, u, p)]) - jnp.array([-h * (2 * w1 * w2 + w2 ** 2),
                                                               h * w1 ** 2]) - G
        return jnp.concatenate([x[2:4], jnp.linalg.solve(M, tau), jnp.zeros(4)])
    return f


def _release(x, p):
    """The ball leaves the hand: its position and velocity kept in the last four states."""
    q1, q12 = x[0], x[0] + x[1]
    pos = jnp.array([p["l1"] * jnp.cos(q1) + p["l2"] * jnp.cos(q12),
                     p["l1"] * jnp.sin(q1) + p["l2"] * jnp.sin(q12)])
    J = jnp.array([[-p["l1"] * jnp.sin(q1) - p["l2"] * jnp.sin(q12), -p["l2"] * jnp.sin(q12)],
                   [p["l1"] * jnp.cos(q1) + p["l2"] * jnp.cos(q12), p["l2"] * jnp.cos(q12)]])
    return jnp.concatenate([x[:4], pos, J @ x[2:4]])


def _terminal(x, p):
    b = x[4:8]
    t = (b[3] + jnp.sqrt(b[3] ** 2 + 2 * p["g"] * (p["H"] + b[1]))) / p["g"]
    return p["Qland"] * (b[0] + b[2] * t - p["D"]) ** 2 + p["Qrest"] * (x[2] ** 2 + x[3] ** 2)


def _running(x, u, p):
    return p["r"] * (u[0] ** 2 + _elbow(x, u, p) ** 2 + u[2] ** 2)


def throwing_arm(N=(30, 25)):
    return so.HybridProblem(
        [so.Phase(_arm(P["mb"]), _running, N[0], 0.5), so.Phase(_arm(0.0), _running, N[1], 0.4)],
        [so.Transition(reset=_release)], _terminal, 8, 3,
        x0=np.array([-np.pi / 2, 0, 0, 0, 0, 0, 0, 0]), params=dict(P),
        u_min=[-30.0, -2.5, 0.0], u_max=[30.0, 2.5, 1.0],
        duration_cost=lambda d, p: p["w"] * jnp.sum(d), integrator="rk4")


def test_final_gains_where_the_unregularized_pass_fails_are_not_shrunk_to_zero():
    """The default options, 200 iterations: before, max |L| 0.029 / 0.027 (N 30/25) and
    1.9e-7 (N 60/50), against 0.92 / 0.95 and 2.2 now. The trajectory is the solve's either
    way (only the gains' pass changed: J 0.93377 before and after)."""
    prob = throwing_arm()
    sol = so.solve(prob, u_init=np.array([5.0, 0.0, 0.5]), durations=[0.389, 0.257])
    assert sol.status == so.Status.MAX_ITERATIONS and np.isfinite(sol.cost)
    biggest = [float(np.abs(L).max()) for L in sol.gains]
    assert min(biggest) > 0.3, biggest
    # the gains' regularization is reported: the solve's own mu here, not the 3.7e10 of old
    assert 0.0 < sol.info["gains_mu"] < 1e3


def test_the_gains_regularization_is_reported():
    """0 where the unregularized model is positive definite (an LQ problem); the regularized
    gains of a solve whose own mu grew large say so (they were silent)."""
    from lq import random_params, switched_problem
    rng = np.random.default_rng(3)
    lq = switched_problem(random_params(rng, 3, 2), rng.normal(size=3))
    sol = so.solve(lq, np.ones(2) * 3.0, options=so.ILQROptions(mu_init=0.0))
    assert sol.status == so.Status.CONVERGED and sol.info["gains_mu"] == 0.0
    temporal = so.solve_spatiotemporal(lq, np.ones(2), progress=False)
    assert temporal.info["gains_mu"] == 0.0
