r"""The discretized hybrid problem: one model per phase and the one rollout through them.

A :class:`~stiffopt.HybridProblem` (:mod:`stiffopt.hybrid`) says *what* is optimized; this
module is how its movement is computed, once for every caller:

* :func:`phase_models` -- per phase a :class:`PhaseModel` built from the problem and its
  numbers (:class:`~stiffopt.ProblemData`): the discrete step :math:`F_j(x, u)` (eq. 14,
  Euler or RK4), the running cost :math:`h_j(x, u)\,\Delta t_j`, the step length
  :math:`\Delta t_j`, the reset into the phase :math:`\Delta^j` (eq. 8) and the via-point
  cost :math:`\psi^j` charged on the state before that reset (eq. 9).
* :func:`feedback_law` -- Algorithm 1's control law
  :math:`u = \mathrm{clip}(u_{ref} + \alpha\, l + L (x - x_{ref}))` (eq. 27, the iLQR
  forward pass), used by every rollout, :meth:`stiffopt.Solution.policy`, the event-based
  simulations and the controllers.
* :func:`through_phases` -- the phase sequence: run phase ``j`` from the state its reset
  gives, hand its end state to the next.
* :func:`rollout_phases` -- the one closed-loop (or open-loop) discrete rollout: the solver's
  forward pass (:func:`forward_pass`), :func:`stiffopt.rollout` and the warm starts of the
  temporal loop call it; the Monte-Carlo rollouts (:mod:`stiffopt.montecarlo`: perturbed
  models, shifted or state-triggered switches, RK4 sub-steps) and the continuous replay
  (:mod:`stiffopt.simulate`: adaptive ODE solves) run their own integration inside
  :func:`through_phases` with the same models and law, and the outer loop's exact
  sensitivities (:mod:`stiffopt.temporal.sensitivities`) differentiate the same models.

Multiple shooting (Crocoddyl's FDDP, Mastalli et al. 2020): a trajectory that is not a
rollout of its controls has **gaps** (defects), one per node, each the state the model gives
minus the node's state: :math:`\bar f_0^0 = x_0 - x_0^0` at the initial state,
:math:`\bar f_0^j = \Delta^j(x_{N}^{j-1}) - x_0^j` at a phase start and
:math:`\bar f_{k+1}^j = F_j(x_k^j, u_k^j) - x_{k+1}^j` inside a phase (:func:`gaps_of`);
they are stored per phase as ``(N_j+1, n)`` arrays, row ``k`` the gap arriving at node
``k``. A rollout with gaps and step :math:`\alpha` leaves the fraction :math:`1 - \alpha` of
each gap open, :math:`\hat x_{k+1} = F(\hat x_k, \hat u_k) - (1 - \alpha)\bar f_{k+1}`, so a
full step closes every gap exactly (to the last bit: the subtraction is of an exact zero).
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

Array = Any


# ---------------------------------------------------------------------- discretization
def discrete_step(f: Callable, integrator: str) -> Callable:
    """Discrete dynamics ``F(x, u, dt, params)`` of ``f`` (eq. 14 for Euler)."""
    if integrator == "euler":
        def F(x, u, dt, p):
            return x + dt * f(x, u, p)
    else:
        # The four stages run as one loop (``lax.scan``) over a single traced copy of ``f``:
        # the step's compiled graph and every derivative of it (Jacobians in the local
        # models, the second derivatives of the exact outer Hessian) hold ``f`` once
        # instead of four times. With this change alone the swing's first temporal solve
        # compiled in 20 s instead of 34 s and ran 6 % slower (2-core CPU).
        def F(x, u, dt, p):
            def stage(carry, cb):
                k, acc = carry
                k = f(x + (cb[0] * dt) * k, u, p)
                return (k, acc + cb[1] * k), None

            zero = jnp.zeros_like(x)
            (_, acc), _ = jax.lax.scan(stage, (zero, zero), _RK4_TABLEAU)
            return x + dt * acc
    return F


# RK4's nodes c_i and weights b_i, one row per stage (k_i = f(x + c_i dt k_{i-1}, u)).
_RK4_TABLEAU = (np.array([0.0, 0.5, 0.5, 1.0]), np.array([1.0, 2.0, 2.0, 1.0]) / 6.0)


def time_steps(problem, durations: Array) -> Array:
    """``(K+1,)`` step lengths :math:`\\Delta t_j = \\tau_j / N_j`."""
    return durations / jnp.asarray(problem.num_steps, dtype=jnp.float64)


def initial_state(problem, data) -> Array:
    """``(n,)`` the first state of the movement (``problem.initial_state`` of ``data.x0``)."""
    if problem.initial_state is None:
        return data.x0
    return problem.initial_state(data.x0, data.params)


def apply_reset(tr, x: Array, params) -> Array:
    """The reset map of transition ``tr`` (eq. 8; ``None`` is the identity)."""
    return x if tr.reset is None else tr.reset(x, params)


# ---------------------------------------------------------------------- phase models
class PhaseModel(NamedTuple):
    """Phase ``j`` of a problem at given numbers (built by :func:`phase_models`).

    Attributes:
        dynamics: ``f(x, u, params) -> (n,)`` continuous dynamics (eq. 7).
        F: ``F(x, u, dt, params) -> (n,)`` its discrete step (eq. 14).
        running_cost: ``h(x, u, params) -> ()``.
        dt: ``()`` step length :math:`\\Delta t_j`.
        params: the parameter pytree.
        transition: the :class:`~stiffopt.Transition` into this phase (``None`` for the
            first phase): its reset and its via-point cost on the state before the reset.
    """

    dynamics: Callable
    F: Callable
    running_cost: Callable
    dt: Array
    params: Any
    transition: Any = None

    def step(self, x, u):
        """``(n,)`` the state after one step from ``x`` with the held control ``u``."""
        return self.F(x, u, self.dt, self.params)

    def cost(self, x, u):
        """``()`` the running cost of one step, :math:`h_j(x, u)\\,\\Delta t_j`."""
        return self.running_cost(x, u, self.params) * self.dt

    def enter(self, x):
        """``(n,)`` the first state of this phase from the previous phase's last state."""
        return x if self.transition is None else apply_reset(self.transition, x, self.params)

    def via(self, x):
        """``()`` the via-point cost of the switch into this phase, on the pre-reset ``x``."""
        tr = self.transition
        if tr is None or tr.via_cost is None:
            return jnp.asarray(0.0)
        return tr.via_cost(x, self.params)


def phase_models(problem, data, integrator: Optional[str] = None) -> tuple:
    """One :class:`PhaseModel` per phase of ``problem`` at the numbers ``data``.

    Args:
        integrator: the discrete step's integrator (default the problem's).
    """
    dts = time_steps(problem, data.durations)
    integ = problem.integrator if integrator is None else integrator
    return tuple(PhaseModel(ph.dynamics, discrete_step(ph.dynamics, integ), ph.running_cost,
                            dts[j], data.params,
                            problem.transitions[j - 1] if j > 0 else None)
                 for j, ph in enumerate(problem.phases))


def feedback_law(u_ref, x_ref, L, x, lo=None, hi=None, *, l=None, alpha=0.0):
    r"""The control :math:`u = \mathrm{clip}(u_{ref} + \alpha\, l + L (x - x_{ref}), lo, hi)`.

    Algorithm 1's feedback law (eq. 27) for ``l = None``; with the feedforward ``l`` of a
    backward pass and the step ``alpha``, the iLQR forward pass. NumPy or JAX arrays alike
    (JAX inside traced code).

    Args:
        u_ref: ``(m,)``; x_ref: ``(n,)``; L: ``(m, n)``; x: ``(n,)``;
        lo, hi: ``(m,)`` bounds, or ``None`` for no clipping.
    """
    u = u_ref if l is None else u_ref + alpha * l
    u = u + L @ (x - x_ref)
    if lo is None:
        return u
    return (jnp if isinstance(u, jax.Array) else np).clip(u, lo, hi)


def through_phases(models, x_start, run_phase: Callable) -> list:
    """Run the phase sequence: ``run_phase(j, model, x) -> (x_end, out)`` from the first
    state of each phase (``x_start``, then the reset of the previous phase's ``x_end``).

    Returns:
        the list of the ``out`` of every phase.
    """
    x, outs = x_start, []
    for j, model in enumerate(models):
        if j > 0:
            x = model.enter(x)
        x, out = run_phase(j, model, x)
        outs.append(out)
    return outs


class Law(NamedTuple):
    """A time-indexed feedback law per phase (:func:`feedback_law` at every node).

    Attributes:
        xs: per phase ``(N_j+1, n)`` reference states; l: per phase ``(N_j, m)`` feedforward
        (or ``None``); L: per phase ``(N_j, m, n)`` gains; u_min, u_max: ``(m,)`` bounds.
    """

    xs: tuple
    l: Optional[tuple]
    L: tuple
    u_min: Array
    u_max: Array


def rollout_phases(models, x_start, us, law: Optional[Law] = None, alpha=0.0, gaps=None):
    r"""The discrete rollout through all phases, open loop or under a feedback law.

    Args:
        models: :func:`phase_models`.
        x_start: ``(n,)`` the initial state.
        us: per phase ``(N_j, m)`` controls: the commands (open loop, not clipped) or the
            reference controls :math:`u_{ref}` of ``law``.
        law: ``None`` (open loop) or a :class:`Law`: :math:`u_k = \mathrm{clip}(u_k +
            \alpha l_k + L_k (x_k - x_{ref,k}))`.
        alpha: the step of the feedforward (with ``law``) and of the gap closing.
        gaps: ``None`` (a single-shooting rollout) or per phase ``(N_j+1, n)`` gaps of the
            reference trajectory (module docstring): node ``k`` is the model's state minus
            ``(1 - alpha)`` times its gap.

    Returns:
        ``(xs, us)``: per phase ``(N_j+1, n)`` states and ``(N_j, m)`` applied controls; with
        ``gaps`` also the new gaps (the model's state minus the node's, per node).
    """
    keep = None if gaps is None else (1.0 - alpha)

    def run_phase(j, model, x):
        x_model = x
        if keep is not None:
            x = x_model - keep * gaps[j][0]

        def body(xk, inp):
            if law is None:
                uk = inp["u"]
            else:
                uk = feedback_law(inp["u"], inp["x"], inp["L"], xk, law.u_min, law.u_max,
                                  l=inp.get("l"), alpha=alpha)
            xn = model.step(xk, uk)
            if keep is None:
                return xn, (xn, uk)
            x_node = xn - keep * inp["gap"]
            return x_node, (x_node, uk, xn - x_node)

        inp = {"u": us[j]}
        if law is not None:
            inp.update(x=law.xs[j][:-1], L=law.L[j])
            if law.l is not None:
                inp["l"] = law.l[j]
        if keep is not None:
            inp["gap"] = gaps[j][1:]
        x_end, out = jax.lax.scan(body, x, inp)
        states = jnp.concatenate([x[None], out[0]], axis=0)
        if keep is None:
            return x_end, (states, out[1])
        return x_end, (states, out[1], jnp.concatenate([(x_model - x)[None], out[2]], axis=0))

    outs = through_phases(models, x_start, run_phase)
    return tuple(tuple(o[i] for o in outs) for i in range(len(outs[0])))


def gaps_of(models, x_start, xs, us) -> tuple:
    """Per phase ``(N_j+1, n)`` gaps of the trajectory ``xs`` under the controls ``us``
    (module docstring): zero everywhere for a rollout of ``us`` from ``x_start``."""
    out = []
    for j, model in enumerate(models):
        first = x_start if j == 0 else model.enter(xs[j - 1][-1])
        nxt = jax.vmap(model.step)(xs[j][:-1], us[j])
        out.append(jnp.concatenate([(first - xs[j][0])[None], nxt - xs[j][1:]], axis=0))
    return tuple(out)


def max_gap(gaps) -> Array:
    """``()`` the largest absolute entry of per-phase gaps."""
    return jnp.max(jnp.stack([jnp.max(jnp.abs(g)) for g in gaps]))


GAP_TOL = 1e-12
"""Gaps count as closed when every one is below ``GAP_TOL * max(1, max |x|)``: round-off of
the states' own size (a full step closes them exactly, to 0)."""


def gaps_closed(gaps, xs) -> Array:
    """``()`` bool: every gap below :data:`GAP_TOL` relative to the states' size."""
    scale = jnp.maximum(1.0, jnp.max(jnp.stack([jnp.max(jnp.abs(x)) for x in xs])))
    return max_gap(gaps) <= GAP_TOL * scale


ACCEPT_INCREASE = 2.0
"""FDDP's ``th_acceptnegstep``: a step whose model predicts a cost *increase* (closing gaps
can cost) is accepted while the actual increase is below this many times the predicted."""


def expected_reduction(alpha, dV1, dV2, gap_terms, gaps, xs_try, xs) -> Array:
    r"""FDDP's expected cost reduction of a step ``alpha`` from a trajectory with gaps
    (Mastalli et al. 2020; Crocoddyl's ``SolverFDDP::expectedImprovement``):
    :math:`\alpha (d_1 + d_v) + \tfrac12 \alpha^2 (d_2 - 2 d_v)` with
    :math:`d_1 = -dV_1 + G_1`, :math:`d_2 = -2 dV_2 + G_2` from the backward pass
    (:func:`stiffopt.riccati.backward_pass`) and :math:`d_v = \sum \bar f^T V_{xx}
    (\hat x - x)` over the nodes of the trial trajectory ``xs_try``. Without gaps it is
    iLQR's :math:`-(\alpha\, dV_1 + \alpha^2 dV_2)`; at :math:`\alpha = 1` it is the local
    model's exact reduction (its cost change along a full step)."""
    G1, G2, w = gap_terms
    dv = sum(jnp.sum(wj * (a - b)) for wj, a, b in zip(w, xs_try, xs))
    return alpha * (-dV1 + G1 + dv) + 0.5 * alpha * alpha * (-2.0 * dV2 + G2 - 2.0 * dv)


def accepts_with_gaps(expected, reduction, c1) -> Array:
    """FDDP's acceptance of a step from a trajectory with open gaps: a predicted reduction
    must be realized to the fraction ``c1``; a predicted increase may be exceeded up to
    :data:`ACCEPT_INCREASE` times."""
    return jnp.where(expected > 0, reduction > c1 * expected,
                     reduction > ACCEPT_INCREASE * expected)


class Derivatives(NamedTuple):
    """Local models along the nominal trajectory; per-phase tuples.

    Attributes:
        A: ``(N_j, n, n)``; B: ``(N_j, n, m)`` (eq. 14).
        lx: ``(N_j, n)``; lu: ``(N_j, m)``; lxx: ``(N_j, n, n)``; luu: ``(N_j, m, m)``;
            lux: ``(N_j, m, n)`` derivatives of the step cost :math:`h\\,\\Delta t_j`.
        Gamma: ``(K, n, n)`` reset Jacobians (eq. 15).
        psi_x: ``(K, n)``; psi_xx: ``(K, n, n)`` via-point cost derivatives.
        phi_x: ``(n,)``; phi_xx: ``(n, n)`` terminal cost derivatives.
        gaps: per phase ``(N_j+1, n)`` gaps of a multiple-shooting trajectory, or ``None``.
        first: ``(n,)`` the first state, for problems with free first-state components
            (``HybridProblem.free_initial``; their step is bounded around it), or ``None``.
    """

    A: tuple
    B: tuple
    lx: tuple
    lu: tuple
    lxx: tuple
    luu: tuple
    lux: tuple
    Gamma: tuple
    psi_x: tuple
    psi_xx: tuple
    phi_x: jnp.ndarray
    phi_xx: jnp.ndarray
    gaps: Optional[tuple] = None
    first: Optional[jnp.ndarray] = None



# ---------------------------------------------------------------------- local models (eqs. 14-16)
def linearize(problem, data, xs, us):
    """``(A, B, Gamma)``: step Jacobians per phase (eq. 14) and reset Jacobians (eq. 15)."""
    models = phase_models(problem, data)
    A, B = [], []
    for j, model in enumerate(models):
        a, b = jax.vmap(jax.jacfwd(model.step, argnums=(0, 1)))(xs[j][:-1], us[j])
        A.append(a)
        B.append(b)
    Gamma = tuple(jnp.eye(problem.state_dim) if model.transition.reset is None
                  else jax.jacfwd(model.enter)(xs[j - 1][-1])
                  for j, model in enumerate(models) if j > 0)
    return tuple(A), tuple(B), Gamma


def quadratize(problem, data, xs, us):
    """Derivatives of the composite cost (eq. 16), as the cost fields of Derivatives."""
    n = problem.state_dim
    models = phase_models(problem, data)
    lx, lu, lxx, luu, lux = [], [], [], [], []
    for j, model in enumerate(models):
        def step_cost(z, model=model):
            return model.cost(z[:n], z[n:])

        z = jnp.concatenate([xs[j][:-1], us[j]], axis=1)
        g = jax.vmap(jax.grad(step_cost))(z)
        H = jax.vmap(jax.hessian(step_cost))(z)
        lx.append(g[:, :n])
        lu.append(g[:, n:])
        lxx.append(H[:, :n, :n])
        luu.append(H[:, n:, n:])
        lux.append(H[:, n:, :n])
    pre = [xs[j - 1][-1] for j in range(1, len(models))]        # the pre-jump states
    psi_x = [jax.grad(m.via)(x) for m, x in zip(models[1:], pre)]
    psi_xx = [jax.hessian(m.via)(x) for m, x in zip(models[1:], pre)]
    p = data.params
    phi_x = jax.grad(problem.terminal_cost)(xs[-1][-1], p)
    phi_xx = jax.hessian(problem.terminal_cost)(xs[-1][-1], p)
    return (tuple(lx), tuple(lu), tuple(lxx), tuple(luu), tuple(lux), tuple(psi_x),
            tuple(psi_xx), phi_x, phi_xx)


def derivatives(problem, data, xs, us) -> Derivatives:
    A, B, Gamma = linearize(problem, data, xs, us)
    lx, lu, lxx, luu, lux, psi_x, psi_xx, phi_x, phi_xx = quadratize(problem, data, xs, us)
    d = Derivatives(A, B, lx, lu, lxx, luu, lux, Gamma, psi_x, psi_xx, phi_x, phi_xx)
    if problem.free_initial:
        d = parameter_curvature(problem, data, d, xs, us)._replace(first=xs[0][0])
    return d


def costates(problem, d: Derivatives) -> tuple:
    r"""Per phase ``(N_j, n)``: :math:`\lambda_{k+1} = \partial J / \partial x_{k+1}` with
    the controls held, for every step ``k`` (the adjoint recursion :math:`\lambda_N =
    \phi_x`, :math:`\lambda_k = l_{x,k} + A_k^T \lambda_{k+1}`, through each jump
    :math:`\lambda^- = \psi_x + \Gamma^T \lambda^+`); at a stationary point the value
    gradients :math:`V_x` of the backward pass."""
    lam = d.phi_x
    out = [None] * problem.num_phases
    for j in reversed(range(problem.num_phases)):
        def back(lm, inp):
            A, lx = inp
            return lx + A.T @ lm, lm
        lam, out[j] = jax.lax.scan(back, lam, (d.A[j], d.lx[j]), reverse=True)
        if j > 0:
            lam = d.psi_x[j - 1] + d.Gamma[j - 1].T @ lam
    return tuple(out)


def parameter_curvature(problem, data, d: Derivatives, xs, us) -> Derivatives:
    r"""The local model of a problem with free first-state components ``f``
    (``problem.free_initial``, parameters the dynamics hold constant) with the second
    derivatives of the dynamics along them: :math:`\lambda_{k+1}^T \partial^2 F /
    \partial z_f \partial (z, u)` added to the rows and columns ``f`` of :math:`l_{zz}` and
    :math:`l_{uz}` (and the reset's to :math:`\psi_{zz}`), with the costates
    :math:`\lambda` of :func:`costates`. iLQR's Gauss-Newton model drops them; for a
    parameter that scales time (:mod:`stiffopt.temporal.joint`) they are of the size of the
    rest (the Gauss-Newton curvature of the log duration had the wrong sign from the
    swing's zero-control start, measured) and the step along the parameter needs them.
    Along the other components the model stays iLQR's. Cost: ``len(f)``
    forward-over-reverse products per node."""
    f = jnp.asarray(problem.free_initial)
    n = problem.state_dim
    E = jnp.zeros((f.shape[0], n)).at[jnp.arange(f.shape[0]), f].set(1.0)
    lams = costates(problem, d)
    models = phase_models(problem, data)

    def rows(fn, z, *rest):
        """``len(f)`` rows of the Hessian of the scalar ``fn(z, *rest)`` along ``e_f``."""
        grad = jax.grad(fn, argnums=tuple(range(1 + len(rest))))
        return jax.vmap(lambda e: jax.jvp(lambda zz: grad(zz, *rest), (z,), (e,))[1])(E)

    def add_rows(H, R):
        """``H (n, n)`` plus the rows ``R (nf, n)`` at ``f`` and their transpose, once."""
        return H.at[f, :].add(R).at[:, f].add(R.T).at[f[:, None], f[None, :]].add(-R[:, f])

    lxx, lux, psi_xx = list(d.lxx), list(d.lux), list(d.psi_xx)
    for j, model in enumerate(models):
        Rz, Ru = jax.vmap(lambda z, u, lm, model=model: rows(
            lambda zz, uu: lm @ model.step(zz, uu), z, u))(xs[j][:-1], us[j], lams[j])
        lxx[j] = jax.vmap(add_rows)(lxx[j], Rz)
        lux[j] = lux[j].at[:, :, f].add(jnp.swapaxes(Ru, 1, 2))
        if j > 0 and model.transition.reset is not None:
            lam0 = d.lx[j][0] + d.A[j][0].T @ lams[j][0]     # the costate after the reset
            (R,) = rows(lambda zz: lam0 @ model.enter(zz), xs[j - 1][-1])
            psi_xx[j - 1] = add_rows(psi_xx[j - 1], R)
    return d._replace(lxx=tuple(lxx), lux=tuple(lux), psi_xx=tuple(psi_xx))


# ---------------------------------------------------------------------- cost
class CostBreakdown(NamedTuple):
    """Terms of the composite cost (eq. 9).

    Attributes:
        total: ``()`` the whole cost J.
        terminal: ``()`` :math:`\\phi(x(T_f))`.
        via: ``(K,)`` via-point costs :math:`\\psi^j(x(T_j^-))`.
        running: ``(K+1,)`` running cost integrated over each phase.
        duration: ``()`` the duration cost :math:`c(\\tau)` (0 if none).
    """

    total: Array
    terminal: Array
    via: Array
    running: Array
    duration: Array


def trajectory_cost(problem, data, xs, us) -> CostBreakdown:
    """The composite cost (eq. 9) of a discretized hybrid trajectory."""
    dts = time_steps(problem, data.durations)
    p = data.params
    running = jnp.stack([
        jnp.sum(jax.vmap(ph.running_cost, in_axes=(0, 0, None))(xs[j][:-1], us[j], p)) * dts[j]
        for j, ph in enumerate(problem.phases)])
    via = jnp.stack([jnp.asarray(0.0) if tr.via_cost is None else tr.via_cost(xs[j][-1], p)
                     for j, tr in enumerate(problem.transitions)]) \
        if problem.transitions else jnp.zeros((0,))
    terminal = problem.terminal_cost(xs[-1][-1], p)
    dur = jnp.asarray(0.0) if problem.duration_cost is None \
        else problem.duration_cost(data.durations, p)
    total = terminal + jnp.sum(via) + jnp.sum(running) + dur
    return CostBreakdown(total, terminal, via, running, dur)


def finite_cost(problem, data, xs, us) -> Array:
    """``()`` the cost of a trajectory, ``inf`` where it or its states are not finite (a
    line search then rejects it)."""
    cost = trajectory_cost(problem, data, xs, us).total
    finite = jnp.isfinite(cost) & jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in xs]))
    return jnp.where(finite, cost, jnp.inf)


def forward_pass(problem, data, xs, us, l, L, alpha, gaps=None):
    """The iLQR forward pass: the closed-loop rollout of the law ``(xs, us, l, L)`` with step
    ``alpha`` (:func:`rollout_phases`); returns ``(xs_new, us_new, cost)``, and with ``gaps``
    also the new gaps. A non-finite rollout has cost ``inf``. With free first-state
    components (``problem.free_initial``; ``l`` then ends with their step) the rollout
    starts from the nominal first state moved by ``alpha`` times that step."""
    x_start = initial_state(problem, data)
    if problem.free_initial and len(l) > problem.num_phases:
        x_start = xs[0][0].at[jnp.asarray(problem.free_initial)].add(alpha * l[-1].step)
    out = rollout_phases(phase_models(problem, data), x_start, us,
                         Law(xs, l, L, data.u_min, data.u_max), alpha, gaps)
    return out[0], out[1], finite_cost(problem, data, out[0], out[1]), *out[2:]
