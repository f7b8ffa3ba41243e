"""trajax iLQR and Crocoddyl on a fixed-time, single-phase :class:`~suite.spec.SuiteProblem`.

Both use stiffopt's discrete step (:func:`stiffopt.hybrid.discrete_step`, the problem's
integrator) and its cost per step, ``h(x, u) dt`` and the terminal cost, so the three
solvers minimize the same function of the same controls, from the same initial guess.

* trajax (google/trajax, ``optimizers.ilqr``, its default stopping rule, ``maxiter`` 1000):
  installed in the environment, or imported from a source tree named by the
  ``STIFFOPT_TRAJAX_SRC`` environment variable / ``--trajax-src`` (a checkout or a bare git
  repository, e.g. a mirror of github.com/google/trajax); skipped with a note otherwise.
* Crocoddyl (``SolverBoxFDDP`` with bounds, ``SolverFDDP`` without, default ``th_stop``,
  ``maxiter`` 1000): a Python ``ActionModelAbstract`` whose ``calc`` / ``calcDiff`` call
  compiled JAX functions of one node, so its time includes one Python call per node and
  iteration (the C++ models of benchmarks/crocoddyl_peer.py cannot express these problems).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from stiffopt.hybrid import discrete_step

from .spec import SuiteProblem

TRAJAX_ENV = "STIFFOPT_TRAJAX_SRC"


def import_trajax(src=None):
    """``trajax.optimizers`` or ``(None, note)``: from the environment, else from ``src`` /
    ``$STIFFOPT_TRAJAX_SRC`` (a source folder, or a git repository exported to a temporary
    folder with ``git archive``)."""
    try:
        from trajax import optimizers
        return optimizers, None
    except ImportError:
        pass
    src = src or os.environ.get(TRAJAX_ENV)
    if not src:
        return None, (f"trajax not installed and no source given ({TRAJAX_ENV} or "
                      "--trajax-src): trajax skipped")
    path = src
    if not os.path.isdir(os.path.join(src, "trajax")):
        path = tempfile.mkdtemp(prefix="trajax-src-")
        try:
            arch = subprocess.run(["git", "-C", src, "archive", "HEAD"], check=True,
                                  capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", path], input=arch, check=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            return None, f"{src}: not a trajax source tree or git repository ({exc}): skipped"
    sys.path.insert(0, path)
    try:
        from trajax import optimizers
        return optimizers, None
    except ImportError as exc:
        return None, f"trajax from {src} does not import ({exc}): skipped"


def _pieces(sp: SuiteProblem):
    prob = sp.stiffopt_problem()
    data = prob.data()
    p, ph = data.params, prob.phases[0]
    N = ph.num_steps
    dt = float(sp.durations[0]) / N
    F = discrete_step(ph.dynamics, prob.integrator)
    step = lambda x, u: F(x, u, dt, p)               # noqa: E731
    cost = lambda x, u: ph.running_cost(x, u, p) * dt  # noqa: E731
    term = lambda x: prob.terminal_cost(x, p)        # noqa: E731
    const = 0.0 if prob.duration_cost is None else float(prob.duration_cost(data.durations, p))
    return prob, step, cost, term, N, const


def _median(fn, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def solve_trajax(sp: SuiteProblem, optimizers, repeats=3, maxiter=1000) -> dict:
    prob, step, cost, term, N, const = _pieces(sp)

    def tcost(x, u, t):
        return jnp.where(t == N, term(x), cost(x, u))

    def tdyn(x, u, t):
        return step(x, u)

    run = jax.jit(lambda x0, U: optimizers.ilqr(tcost, tdyn, x0, U, maxiter=maxiter))
    x0 = jnp.asarray(sp.x0, dtype=float)
    U0 = jnp.tile(jnp.asarray(sp.guess), (N, 1))
    jax.block_until_ready(run(x0, U0))                # compile
    s, out = _median(lambda: jax.block_until_ready(run(x0, U0)), repeats)
    it = int(out[6])
    return {"J": float(out[2]) + const, "iterations": it, "solve_s": s,
            "status": "max_iter" if it >= maxiter else "converged"}


def _put(target, value):
    """Write into a Crocoddyl data array in place (a 1-control model exposes some blocks
    as vectors)."""
    target[...] = np.asarray(value).reshape(target.shape)


def solve_crocoddyl(sp: SuiteProblem, repeats=3, maxiter=1000) -> dict:
    import crocoddyl
    prob, step, cost, term, N, const = _pieces(sp)
    n, m = sp.state_dim, sp.control_dim
    run_d = jax.jit(lambda x, u: (step(x, u), cost(x, u), *jax.jacfwd(step, (0, 1))(x, u),
                                  *jax.grad(cost, (0, 1))(x, u),
                                  jax.hessian(cost, (0, 1))(x, u)))
    run_c = jax.jit(lambda x, u: (step(x, u), cost(x, u)))
    term_d = jax.jit(lambda x: (term(x), jax.grad(term)(x), jax.hessian(term)(x)))

    class Node(crocoddyl.ActionModelAbstract):
        def __init__(self, terminal):
            crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(n), m, 0)
            self.terminal = terminal
            if sp.bounded and not terminal:
                self.u_lb, self.u_ub = np.asarray(sp.u_min, float), np.asarray(sp.u_max, float)

        def calc(self, data, x, u=None):
            if self.terminal or u is None:
                data.cost = float(term_d(x)[0])
                data.xnext[:] = x
                return
            xn, c = run_c(x, u)
            data.xnext[:] = np.asarray(xn)
            data.cost = float(c)

        def calcDiff(self, data, x, u=None):
            if self.terminal or u is None:
                _, g, H = term_d(x)
                _put(data.Lx, g)
                _put(data.Lxx, H)
                return
            _, _, A, B, lx, lu, ((lxx, lxu), (_, luu)) = run_d(x, u)
            for name, v in (("Fx", A), ("Fu", B), ("Lx", lx), ("Lu", lu), ("Lxx", lxx),
                            ("Lxu", lxu), ("Luu", luu)):
                _put(getattr(data, name), v)

    running = Node(False)
    shooting = crocoddyl.ShootingProblem(np.asarray(sp.x0, float), [running] * N, Node(True))
    us0 = [np.asarray(sp.guess, float).copy() for _ in range(N)]
    xs0 = shooting.rollout(us0)
    name = "SolverBoxFDDP" if sp.bounded else "SolverFDDP"

    def go():
        s = getattr(crocoddyl, name)(shooting)
        ok = s.solve(xs0, us0, maxiter, False)
        return s, ok

    go()                                               # compile the JAX node functions
    t, (s, ok) = _median(go, repeats)
    return {"J": float(s.cost) + const, "iterations": int(s.iter), "solve_s": t,
            "status": "converged" if ok else f"stop {s.stop:.2e}", "variant": name}
