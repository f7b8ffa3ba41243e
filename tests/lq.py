"""Linear-quadratic hybrid test problems shared by the tests (module-level callables, so
that every problem of the same sizes reuses one compiled solver)."""
import jax
import jax.numpy as jnp
import numpy as np

import stiffopt as so


def f0(x, u, p):
    return p["A0"] @ x + p["B0"] @ u


def f1(x, u, p):
    return p["A1"] @ x + p["B1"] @ u


def h(x, u, p):
    return x @ p["Q"] @ x + u @ p["R"] @ u + p["q"] @ x


def phi(x, p):
    e = x - p["xf"]
    return e @ p["Qf"] @ e


def psi(x, p):
    e = x - p["xv"]
    return e @ p["Qv"] @ e


def reset(x, p):
    return p["G"] @ x + p["g"]


def random_params(rng, n, m):
    def spd(k, s=1.0):
        a = rng.normal(size=(k, k))
        return s * (a @ a.T / k + 0.1 * np.eye(k))
    return {"A0": 0.5 * rng.normal(size=(n, n)), "B0": rng.normal(size=(n, m)),
            "A1": 0.5 * rng.normal(size=(n, n)), "B1": rng.normal(size=(n, m)),
            "Q": spd(n), "R": spd(m), "q": rng.normal(size=n), "Qf": spd(n, 5.0),
            "xf": rng.normal(size=n), "Qv": spd(n, 3.0), "xv": rng.normal(size=n),
            "G": np.eye(n) + 0.3 * rng.normal(size=(n, n)), "g": rng.normal(size=n)}


def switched_problem(params, x0, N=(8, 6), durations=(1.0, 0.7), u_min=None, u_max=None,
                     integrator="euler"):
    n = x0.shape[0]
    m = params["B0"].shape[1]
    return so.HybridProblem(
        [so.Phase(f0, h, N[0], durations[0]), so.Phase(f1, h, N[1], durations[1])],
        [so.Transition(reset, psi)], phi, n, m, x0=x0,
        params={k: jnp.asarray(v) for k, v in params.items()}, u_min=u_min, u_max=u_max,
        integrator=integrator)


def dense_quadratic(problem):
    """Exact Hessian and gradient of J(U) at U = 0 (J is quadratic in U for these problems),
    computed by autodiff of the open-loop rollout cost: independent of the Riccati pass."""
    data = problem.data()
    Ns, m = problem.num_steps, problem.control_dim

    def J(flat):
        us = tuple(jnp.reshape(a, (N, m)) for a, N in
                   zip(jnp.split(flat, np.cumsum([N * m for N in Ns])[:-1]), Ns))
        return so.total_cost(problem, data, us)

    z = jnp.zeros(sum(Ns) * m)
    return np.asarray(jax.hessian(J)(z)), np.asarray(jax.grad(J)(z)), float(J(z)), J
