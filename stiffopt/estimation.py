r"""Online estimation of model parameters from the measured motion (adaptive MPC).

A receding-horizon controller (:mod:`stiffopt.mpc`) re-plans with the model it is given.
Where the robot differs from that model (a mass or an inertia off by a few percent), every
re-plan makes the same error again, and over a long movement (the multi-swing's 5.8 s
pumping) the error accumulates in phase. :class:`ParameterEstimator` fits the parameters
to the motion seen so far, and the controller plans with the estimate
(``MPCController(estimator=...)``).

The fit is discrete and one step at a time. The estimator records each control sample's
phase, time, measured state and the control applied from it. For every pair of
consecutive samples within one phase (no event between them) it forms the residual of the
problem's own discrete step over the samples' time interval, with the control held:

.. math:: r_k(\theta) = W \bigl(x_{k+1} - F_j(x_k, u_k, t_{k+1} - t_k;\ p(\theta))\bigr).

The estimated parameters are multiplicative, :math:`p_i = \bar p_i e^{\theta_i}` around
the nominal :math:`\bar p`, each a leaf of the parameter pytree named by its path
(``"robot.m1"``). :math:`\theta` minimizes

.. math:: \tfrac12 \sum_k |r_k(\theta)|^2 + \tfrac12 \rho \sum_i \theta_i^2,

a prior toward the nominal model that keeps parameter combinations the motion does not
excite where they were. The minimizer is Levenberg-Marquardt: ``iterations`` steps per
update, warm-started from the last estimate, with the residuals' Jacobian by ``jax.jacfwd``
in :math:`\theta`. Each step stays within ``max_log`` of the nominal value per parameter.

The weights :math:`W` are one per state component, fixed at the first update from the
spread of the recorded steps, :math:`1 / \max(\operatorname{std}_k (x_{k+1} - x_k)_i,
\epsilon)`. The residual of a component is then measured against how much that component
moves per step, whatever its unit.

Compiled code: the samples sit in a fixed-size window of the last ``window`` transitions
(a ring buffer, with a validity mask), so every update runs the same compiled function
whatever the number of samples so far. The parameter values are traced. ``derive``
recomputes the parameters that are functions of others (the multi-swing's mirrored robot)
after each estimate.

Why one-step residuals and not a fit of whole trajectories: they are linear in the data,
need no integration of the model over the window (which, on an unstable swing, would
diverge from the robot's motion for any wrong parameter), and a step of 5-10 ms is where
the problem's own integrator is accurate (RK4: its local error is far below a 1 %
parameter's effect on one step).
"""
from __future__ import annotations

from functools import partial
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .phases import discrete_step
from .temporal.variables import get_param, has_param, set_param


def _with_theta(nominal, paths, theta, derive):
    p = nominal
    for i, path in enumerate(paths):
        p = set_param(p, path, get_param(nominal, path) * jnp.exp(theta[i]))
    return p if derive is None else derive(p)


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _lm_update(steps, paths, derive, iterations, nominal, theta, X, U, Xn, dt, branch, valid,
               W, rho, lam, max_log):
    """``(theta, cost, lam, params)`` after ``iterations`` Levenberg-Marquardt steps (the
    parameters at the new estimate computed here too: no operation outside this compiled
    function); ``branch``: per sample, the index into ``steps`` of its phase's step."""
    nv = theta.shape[0]

    def residuals(th):
        p = _with_theta(nominal, paths, th, derive)

        def one(x, u, xn, h, j):
            if len(steps) == 1:
                return W * (xn - steps[0](x, u, h, p))
            pred = jax.lax.switch(j, [lambda x, u, h, F=F: F(x, u, h, p) for F in steps],
                                  x, u, h)
            return W * (xn - pred)

        r = jax.vmap(one)(X, U, Xn, dt, branch)
        return jnp.where(valid[:, None], r, 0.0).ravel()

    def objective(th, r):
        return 0.5 * jnp.sum(r * r) + 0.5 * rho * jnp.sum(th * th)

    def step(_, c):
        th, lam, _f = c
        r, jvp = jax.linearize(residuals, th)   # the residuals and their Jacobian, one pass
        Jm = jax.vmap(jvp, out_axes=1)(jnp.eye(nv))
        f = objective(th, r)
        g = Jm.T @ r + rho * th
        H = Jm.T @ Jm + rho * jnp.eye(nv)
        # Marquardt's scaling by diag(H); a parameter the window does not excite (a zero
        # column, possible with prior = 0) is damped by lam alone, not left singular
        hd = jnp.diag(H)
        d = -jnp.linalg.solve(H + lam * jnp.diag(jnp.where(hd > 0, hd, 1.0)), g)
        trial = jnp.clip(th + d, -max_log, max_log)
        f_trial = objective(trial, residuals(trial))
        better = f_trial < f
        return (jnp.where(better, trial, th), jnp.where(better, lam / 3.0, lam * 4.0),
                jnp.where(better, f_trial, f))

    th, lam, f = jax.lax.fori_loop(0, iterations, step, (theta, lam, jnp.asarray(jnp.inf)))
    return th, f, lam, _with_theta(nominal, paths, th, derive)


_SEEN = {}
"""``(problem, path)`` pairs already checked by :func:`_check_seen` (a problem's equality is
its structure: an estimator per simulated robot checks once)."""


def _check_seen(problem, path: str, samples: int = 8, seed: int = 0) -> None:
    """Refuse (ValueError) a parameter that no phase's dynamics depends on: the fit matches
    the measured motion *within* phases, so a parameter that enters only a reset map or a
    cost (a restitution coefficient) is never seen, and its estimate stayed at the nominal
    value without a word (a new user's juggling paddle, session 35). Tested by the
    derivative of every phase's dynamics with respect to it at ``samples`` states around
    ``x0`` and controls inside the box: all exactly zero means it does not enter."""
    try:
        if _SEEN.get((problem, path)):
            return
    except TypeError:       # an unhashable problem (parameters in its fields): check again
        pass
    rng = np.random.default_rng(seed)
    x0 = np.asarray(problem.x0, float)
    lo, hi = (np.asarray(b, float) for b in problem.bounds())
    lo, hi = np.where(np.isfinite(lo), lo, -1.0), np.where(np.isfinite(hi), hi, 1.0)
    value = jnp.asarray(get_param(problem.params, path), jnp.float64)
    for ph in problem.phases:
        def f(p, x, u, ph=ph):
            return ph.dynamics(x, u, set_param(problem.params, path, p))
        for _ in range(samples):
            x = x0 + rng.standard_normal(x0.shape)
            u = lo + (hi - lo) * rng.uniform(size=lo.shape)
            d = np.asarray(jax.jacfwd(f)(value, jnp.asarray(x), jnp.asarray(u)))
            if not np.all(d == 0.0):
                try:
                    _SEEN[(problem, path)] = True
                except TypeError:
                    pass
                return
    raise ValueError(f"paths: {path!r} does not enter the dynamics of any phase (its "
                     f"derivative is 0 at {samples} states around x0 in every phase): the "
                     f"estimator fits the motion within phases and cannot see a parameter "
                     f"of a reset map or a cost only")


class ParameterEstimator:
    """Least-squares estimates of named model parameters from the measured motion.

    Args:
        problem: the :class:`~stiffopt.HybridProblem` whose phases' dynamics (and
            integrator) model the robot.
        paths: the parameters to estimate, as paths into the parameter pytree
            (``"robot.m1"``); each must be a positive scalar leaf.
        window: how many of the latest sample-to-sample transitions the fit uses.
        min_samples: no estimate before this many transitions were recorded.
        prior: :math:`\\rho`, the weight of the prior toward the nominal parameters
            (module doc), relative to the residuals' weights.
        iterations: Levenberg-Marquardt steps per update.
        max_log: bound on :math:`|\\log(p_i / \\bar p_i)|`.
        derive: ``derive(params) -> params`` recomputing derived parameters after an
            estimate (``None``: none).

    ``record(phase, t_in_phase, x, u)`` after each control sample; ``update(nominal)``
    returns the parameters to plan with (the nominal ones until ``min_samples``).
    ``estimates`` holds ``(samples, {path: ratio to nominal})`` per update;
    ``nonfinite_states`` counts the recorded states that were NaN or inf (no transition to
    or from them enters the fit). A control that is not finite, a phase out of range or a
    wrong shape is an error.
    """

    def __init__(self, problem, paths: Sequence[str], *, window: int = 300,
                 min_samples: int = 100, prior: float = 1e-3, iterations: int = 2,
                 max_log: float = 0.3, derive: Optional[Callable] = None):
        if not paths or len(set(paths)) != len(paths):
            raise ValueError(f"paths: expected distinct parameter paths, received {paths!r}")
        for name, v, lo in (("window", window, 2), ("min_samples", min_samples, 1),
                            ("iterations", iterations, 1)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
                raise ValueError(f"{name}: expected an integer >= {lo}, received {v!r}")
        if not (np.isfinite(prior) and prior >= 0):
            raise ValueError(f"prior: expected a finite number >= 0, received {prior!r}")
        if not (np.isfinite(max_log) and max_log > 0):
            raise ValueError(f"max_log: expected a finite number > 0, received {max_log!r}")
        for path in paths:
            if not has_param(problem.params, path) or isinstance(
                    get_param(problem.params, path), (dict, tuple)):   # absent, or a subtree
                raise ValueError(f"paths: {path!r} is not a leaf of the problem's "
                                 f"parameters")
            leaf = np.asarray(get_param(problem.params, path), float)
            if leaf.shape != () or not leaf > 0:
                raise ValueError(f"paths: {path!r} must be a positive scalar, received "
                                 f"{leaf!r}")
        for path in paths:
            _check_seen(problem, path)
        self.problem, self.paths = problem, tuple(paths)
        self.window, self.min_samples = int(window), int(min_samples)
        self.prior, self.iterations, self.max_log = float(prior), int(iterations), float(max_log)
        self.derive = derive
        # one branch per distinct dynamics (phases that share theirs share one: under vmap
        # every branch of the switch is evaluated for every sample)
        dyn = []
        for ph in problem.phases:
            if ph.dynamics not in dyn:
                dyn.append(ph.dynamics)
        self._steps = tuple(discrete_step(f, problem.integrator) for f in dyn)
        self._branch = np.array([dyn.index(ph.dynamics) for ph in problem.phases], np.int32)
        self.reset()

    def reset(self):
        """Forget the samples and the estimate (a new run)."""
        n, m, w = self.problem.state_dim, self.problem.control_dim, self.window
        self._X, self._U, self._Xn = np.zeros((w, n)), np.zeros((w, m)), np.zeros((w, n))
        self._dt, self._phase = np.zeros(w), np.zeros(w, np.int32)
        self._valid = np.zeros(w, bool)
        self._count, self._last = 0, None
        self._theta = np.zeros(len(self.paths))
        self._lam = 1e-3
        self._W = None
        self.estimates = []
        self.nonfinite_states = 0

    def record(self, phase: int, t_in_phase: float, x, u):
        """One control sample: the state ``x`` measured at ``t_in_phase`` into ``phase`` and
        the control ``u`` applied from it. A transition is stored from the previous sample
        where both lie in the same phase, the later one later (no event between)."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        K1, n, m = self.problem.num_phases, self.problem.state_dim, self.problem.control_dim
        if isinstance(phase, bool) or not isinstance(phase, (int, np.integer)) or \
                not 0 <= phase < K1:
            raise ValueError(f"phase: expected an integer in 0..{K1 - 1}, received {phase!r}")
        if not np.isfinite(t_in_phase):
            raise ValueError(f"t_in_phase: expected a finite time [s], received {t_in_phase!r}")
        if x.shape != (n,) or u.shape != (m,):
            raise ValueError(f"x, u: expected shapes ({n},) and ({m},), received {x.shape} "
                             f"and {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"u: expected a finite control, received {u.tolist()}")
        finite = bool(np.all(np.isfinite(x)))
        self.nonfinite_states += not finite     # no transition to or from it is stored
        last = self._last
        if last is not None and last[0] == phase and t_in_phase > last[1] + 1e-12 \
                and finite and last[4]:
            i = self._count % self.window
            self._X[i], self._U[i], self._Xn[i] = last[2], last[3], x
            self._dt[i], self._phase[i], self._valid[i] = t_in_phase - last[1], phase, True
            self._count += 1
        self._last = (int(phase), float(t_in_phase), x, u, finite)

    @property
    def samples(self) -> int:
        """Transitions recorded so far."""
        return self._count

    def _fit(self, nominal, theta, valid, W):
        return _lm_update(self._steps, self.paths, self.derive, self.iterations, nominal,
                          jnp.asarray(theta), jnp.asarray(self._X), jnp.asarray(self._U),
                          jnp.asarray(self._Xn), jnp.asarray(self._dt),
                          jnp.asarray(self._branch[self._phase]), jnp.asarray(valid),
                          jnp.asarray(W),
                          jnp.asarray(self.prior), jnp.asarray(self._lam),
                          jnp.asarray(self.max_log))

    def warmup(self, nominal):
        """Compile the update (on an empty window: nothing is estimated or kept), through
        the same conversions as :meth:`update`."""
        self._fit(nominal, np.zeros(len(self.paths)), np.zeros(self.window, bool),
                  np.ones(self.problem.state_dim))

    def update(self, nominal):
        """The parameters to plan with: ``nominal`` with the estimated leaves replaced (after
        ``iterations`` more Levenberg-Marquardt steps on the current window), or ``nominal``
        itself before ``min_samples`` transitions."""
        if self._count < self.min_samples:
            return nominal
        if self._W is None:     # one weight per state component, fixed from the first window
            d = (self._Xn - self._X)[self._valid]
            self._W = 1.0 / np.maximum(np.std(d, axis=0), 1e-9 * max(1.0, np.max(np.abs(d))))
        theta, cost, lam, params = self._fit(nominal, self._theta, self._valid, self._W)
        theta = np.asarray(theta)
        if not (np.all(np.isfinite(theta)) and np.isfinite(float(cost))):
            raise FloatingPointError(f"parameter estimate not finite (log ratios {theta}, "
                                     f"fit cost {float(cost)}): the model at the nominal "
                                     f"parameters or the recorded samples produce NaN or inf")
        self._theta, self._lam = theta, float(np.clip(lam, 1e-9, 1e6))
        self.estimates.append((self._count, dict(zip(self.paths, np.exp(theta).tolist()))))
        return params
