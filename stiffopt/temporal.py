r"""Temporal optimization of switching instants and final time (eqs. 28-32, Algorithm 1).

Each phase gets a scaling factor :math:`\beta_j`, :math:`\Delta t'_j = \Delta t_j/\beta_j`
(eq. 29), so that its duration is :math:`\tau_j = \tau_j^{nom}/\beta_j` and the switching
instants and final time follow by eqs. 31-32. Algorithm 1 alternates an iLQR solve of the
controls at fixed :math:`\beta` (run to convergence, warm-started from the previous
controls, which keep their step index while the grid stretches) with an update of
:math:`\beta`.

Gradient: :math:`\nabla_\beta J` is the exact derivative of the discretized rollout cost
with respect to the durations, **holding the control sequence fixed** (open loop), computed
by the adjoint recursion of the augmented model below (autodiff Jacobians of every step,
cost and reset with respect to state and outer variables; :func:`outer_gradient`, reverse
mode through the rollout, is the independent check in the tests).
Why: at a converged inner solution :math:`U^*(\tau)`, :math:`\partial J/\partial U = 0`
(or satisfies the KKT conditions of the control box), so by the envelope theorem
:math:`dJ^*/d\tau = \partial J(U^*, \tau)/\partial\tau`: the open-loop partial derivative
*is* the exact gradient of the optimal cost :math:`J^*(\tau)`. Holding the feedback policy
fixed instead gives the same value at convergence but costs an extra closed-loop
differentiation. The same argument gives exact gradients for optimized static parameters
(e.g. the constant pre-tension command of Sect. 4.4).

Second derivatives: :func:`optimal_cost_derivatives` gives the exact Hessian of
:math:`J^*(v)` (beyond the paper): the outer variables become constant extra states,
:math:`z = (x, v)`, and one Riccati pass of this augmented system, with the dynamics' and
resets' curvature weighted by the costates (full DDP rather than iLQR's Gauss-Newton model),
re-optimizes the controls for a change of ``v``; the ``vv`` block of the value Hessian at
the first node is :math:`d^2J^*/dv^2` (the Schur complement of the whole Newton system).
The tests check it against an analytic :math:`J^*(T)` and against differences of the
envelope gradient across a switch.

Outer updates (``method``):
    * ``"gradient"`` -- the paper's eq. 30, :math:`\beta \leftarrow \beta - \eta\nabla_\beta J`,
      with :math:`\beta` kept in the box implied by the duration bounds (so it stays > 0).
    * ``"quasi-newton"`` (default, beyond the paper) -- BFGS in :math:`s = \log\tau` with a
      trust region on the step; a step is kept only if the re-optimized cost decreases.
      Working in :math:`\log\tau` keeps durations positive and makes the problem
      scale-free. The BFGS matrix starts as the inverse exact Hessian at the first solve, so
      the first step is a Newton step.

Inner solves of the outer loop (beyond the paper): each is warm-started from the closed-loop
rollout of the previous feedback law at the new durations, and solved to the tolerance
``min(inexact_tol, |step|^2)`` as soon as its cost is below the current timing's (so the
step is accepted), and to the full ``tol`` otherwise (so a rejection is decided on a
converged solve); the loop stops only after a step below its ``tol``, solved to full precision.
On the swing (N = 400) these cut the inner iterations from 233 to 52 for the same optimum
(benchmarks/RESULTS.md).

Compiled code: one inner solve (local models, backward pass, line search and, on a finished
state, the gains only) serves the first solve, every outer step and the final feedback law;
one function gives the outer gradient and, at the first solve only, the exact Hessian; the
RK4 stages are one loop over a single copy of the dynamics. The swing's first solve compiles
in 14-16 s (35 s before these, 2-core CPU; benchmarks/RESULTS.md).

Everything is a pure JAX function (``lax.while_loop``), so a whole spatio-temporal solve
can be ``vmap``-ed over a batch of problem data (:func:`solve_spatiotemporal_batch`).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from functools import partial
from typing import NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .hybrid import (HybridProblem, ProblemData, discrete_step, initial_state, time_steps,
                     total_cost)
from .ilqr import (Derivatives, ILQROptions, ILQRState, RUNNING, Status, backward_pass,
                   forward_pass, ilqr_init, ilqr_loop, init_from_rollout)
from .solver import (check_options, initial_controls, make_solution, traced_options)

METHODS = ("quasi-newton", "gradient")
SHOW_PROGRESS = False
"""Default of ``solve_spatiotemporal(progress=None)``: a tqdm bar over outer iterations
(the ``stiffopt`` command turns it on unless ``--quiet``)."""


@dataclass(frozen=True)
class TemporalOptions:
    """Settings of the outer (temporal) loop of Algorithm 1.

    Attributes:
        method: ``"quasi-newton"`` or ``"gradient"`` (the paper's eq. 30).
        free: which phase durations are optimized (``None``: all).
        duration_bounds: ``(lo, hi)``, each a number or ``(K+1,)``; default
            ``(nominal/4, 4*nominal)``.
        free_params: names of scalar entries of a dict ``params`` optimized with the
            durations (e.g. ``("u2",)`` for fixed stiffness).
        param_bounds: ``{name: (lo, hi)}`` for ``free_params``.
        max_outer: maximum outer iterations.
        tol: stop when the outer step (in log-duration / parameter units) is below it.
        learning_rate: :math:`\\eta` of eq. 30 (``"gradient"`` only).
        trust_radius: initial and maximum step of ``"quasi-newton"``.
        inexact_tol: loosest tolerance of the inner solves while the timing still moves
            (an inner solve reached by step ``s`` may stop at ``min(inexact_tol, |s|^2)``
            once its cost is below the current one); ``None`` solves every inner problem to
            the iLQR ``tol``.
        exact_hessian: start the quasi-Newton matrix from the exact Hessian of
            :math:`J^*` (:func:`optimal_cost_derivatives`); ``False`` starts it from a
            scaled identity, which skips compiling the second-order derivatives (the swing's
            first solve compiles in 10.5 instead of 15 s) at the price of more inner
            iterations.
    """

    method: str = "quasi-newton"
    free: Optional[Sequence[bool]] = None
    duration_bounds: Optional[tuple] = None
    free_params: Sequence[str] = ()
    param_bounds: dict = field(default_factory=dict)
    max_outer: int = 40
    tol: float = 1e-5
    learning_rate: float = 0.01
    trust_radius: float = 0.1
    inexact_tol: Optional[float] = 1e-4
    exact_hessian: bool = True


class _Layout(NamedTuple):
    """Static description of the outer variables (hashable)."""

    free_idx: tuple
    param_names: tuple
    method: str
    exact_hessian: bool = True


class OuterNumbers(NamedTuple):
    nominal: jnp.ndarray  # (K+1,) nominal durations
    lo: jnp.ndarray       # (nv,) bounds of the outer variables
    hi: jnp.ndarray
    tol: jnp.ndarray
    eta: jnp.ndarray
    radius_max: jnp.ndarray
    max_outer: jnp.ndarray
    inexact: jnp.ndarray  # loosest inner tolerance (0: every inner solve at tol)


class OuterState(NamedTuple):
    v: jnp.ndarray        # (nv,) log durations (free ones) then free parameters
    cost: jnp.ndarray
    grad: jnp.ndarray     # (nv,) dJ/dv
    Hinv: jnp.ndarray     # (nv, nv)
    radius: jnp.ndarray
    inner: ILQRState
    iteration: jnp.ndarray
    inner_iterations: jnp.ndarray
    status: jnp.ndarray
    step: jnp.ndarray     # last step size (inf norm)


def _typed(st: OuterState) -> OuterState:
    """Fixed scalar dtypes: init and step states share one signature (no recompiles)."""
    f, i = jnp.float64, jnp.int32
    return st._replace(cost=jnp.asarray(st.cost, f), radius=jnp.asarray(st.radius, f),
                       iteration=jnp.asarray(st.iteration, i),
                       inner_iterations=jnp.asarray(st.inner_iterations, i),
                       status=jnp.asarray(st.status, i), step=jnp.asarray(st.step, f))


def _unpack(layout: _Layout, v, data: ProblemData) -> ProblemData:
    nf = len(layout.free_idx)
    d = data.durations
    if nf:
        d = d.at[jnp.asarray(layout.free_idx)].set(jnp.exp(v[:nf]))
    p = data.params
    if layout.param_names:
        p = dict(p)
        for i, name in enumerate(layout.param_names):
            p[name] = v[nf + i]
    return data._replace(durations=d, params=p)


def _pack(layout: _Layout, data: ProblemData):
    parts = [jnp.log(data.durations[jnp.asarray(layout.free_idx)])] if layout.free_idx else []
    if layout.param_names:
        parts.append(jnp.stack([jnp.asarray(data.params[nm], dtype=jnp.float64)
                                for nm in layout.param_names]))
    return jnp.concatenate(parts) if parts else jnp.zeros((0,))


def outer_gradient(problem, layout, v, data, us):
    """Exact :math:`dJ/dv` with the controls held fixed (envelope theorem, see module doc)."""
    return jax.grad(lambda vv: total_cost(problem, _unpack(layout, vv, data), us))(v)


def _inner(problem, layout, v, data, us, opts, xs, L):
    """Inner solve at ``v``, warm-started from the closed-loop rollout of the previous
    feedback law ``u = us + L (x - xs)`` at the new durations (the controls keep their step
    index while the grid stretches). With ``L = 0`` that is the open-loop rollout of ``us``;
    tracking the previous trajectory instead saves about a fifth of the inner iterations of
    the swing (benchmarks). With ``opts.max_iter = 0`` it only evaluates the feedback gains
    at that rollout (the end of :func:`solve_spatiotemporal`)."""
    d = _unpack(layout, v, data)
    zeros = tuple(jnp.zeros_like(u) for u in us)
    start = init_from_rollout(problem, *forward_pass(problem, d, xs, us, zeros, L, 0.0), opts)
    return ilqr_loop(problem, d, start, opts)


class _AugmentedModel(NamedTuple):
    """First-order local model of the augmented system ``z = (x, v)`` and the functions its
    second-order terms are taken of (see :func:`_augmented_model`)."""

    first: Derivatives   # A, B, lx, lu, Gamma, psi_x, phi_x; the Hessian fields are None
    steps: tuple         # per phase: (step(z, u), cost(z, u), z nodes, controls)
    resets: tuple        # per transition: (reset(z), via(z), z at the switch)
    terminal: object     # terminal(z), with the duration cost
    zT: jnp.ndarray
    n: int               # state dimension (the first n entries of z)


def _augmented_model(problem, layout, v, data, xs, us) -> _AugmentedModel:
    r"""Local models of the problem with the outer variables as constant extra states,
    :math:`z = (x, v)`, :math:`v_{k+1} = v_k`: every step, cost, reset and via point
    depends on ``v`` through :math:`\Delta t_j(v)` and the free parameters."""
    n, nv = problem.state_dim, v.shape[0]
    eye_v = jnp.eye(nv)

    def at(vv):
        d = _unpack(layout, vv, data)
        return time_steps(problem, d.durations), d.params

    def block(Jx, Jv):  # [[Jx, Jv], [0, I]] for one node
        top = jnp.concatenate([Jx, Jv], axis=1)
        return jnp.concatenate([top, jnp.concatenate([jnp.zeros((nv, n)), eye_v], axis=1)])

    steps, A, B, lx, lu = [], [], [], [], []
    for j, ph in enumerate(problem.phases):
        F = discrete_step(ph.dynamics, problem.integrator)

        def step(z, u, j=j, F=F):
            dts, p = at(z[n:])
            return F(z[:n], u, dts[j], p)

        def cost(z, u, j=j, h=ph.running_cost):
            dts, p = at(z[n:])
            return h(z[:n], u, p) * dts[j]

        z = jnp.concatenate([xs[j][:-1], jnp.broadcast_to(v, (xs[j].shape[0] - 1, nv))], axis=1)
        Fz, Fu = jax.vmap(jax.jacfwd(step, argnums=(0, 1)))(z, us[j])
        A.append(jax.vmap(block)(Fz[:, :, :n], Fz[:, :, n:]))
        B.append(jnp.concatenate([Fu, jnp.zeros((Fu.shape[0], nv, Fu.shape[2]))], axis=1))
        gz, gu = jax.vmap(jax.grad(cost, argnums=(0, 1)))(z, us[j])
        lx.append(gz)
        lu.append(gu)
        steps.append((step, cost, z, us[j]))
    zero = lambda x, p: jnp.asarray(0.0)  # noqa: E731
    resets, Gamma, psi_x = [], [], []
    for j, tr in enumerate(problem.transitions):
        reset = tr.reset or (lambda x, p: x)
        rz = lambda z, reset=reset: reset(z[:n], at(z[n:])[1])  # noqa: E731
        ze = jnp.concatenate([xs[j][-1], v])
        Gz = jax.jacfwd(rz)(ze)
        Gamma.append(block(Gz[:, :n], Gz[:, n:]))
        psi = tr.via_cost or zero
        pz = lambda z, psi=psi: psi(z[:n], at(z[n:])[1])  # noqa: E731
        psi_x.append(jax.grad(pz)(ze))
        resets.append((rz, pz, ze))

    def terminal(z):
        d = _unpack(layout, z[n:], data)
        dur = 0.0 if problem.duration_cost is None else problem.duration_cost(d.durations,
                                                                              d.params)
        return problem.terminal_cost(z[:n], d.params) + dur

    zT = jnp.concatenate([xs[-1][-1], v])
    first = Derivatives(tuple(A), tuple(B), tuple(lx), tuple(lu), None, None, None,
                        tuple(Gamma), tuple(psi_x), None, jax.grad(terminal)(zT), None)
    return _AugmentedModel(first, tuple(steps), tuple(resets), terminal, zT, n)


def _costates(m: _AugmentedModel):
    r"""Adjoint recursion of the fixed-control rollout, :math:`\lambda_k = l_{z,k} +
    A_k^T \lambda_{k+1}`, with :math:`\lambda^- = \psi_z + \Gamma^T \lambda^+` at a switch.

    Returns ``(lam0, nexts, posts)``: the costate at the first node (its reverse-mode
    derivative of the cost), per phase the costates :math:`\lambda_{k+1}` of its steps, and
    per phase the costate at its first node (after the reset into it)."""
    d = m.first
    K1 = len(d.A)

    def adj(lam_next, inp):
        Aj, lxj = inp
        return lxj + Aj.T @ lam_next, lam_next

    lam, nexts, posts = d.phi_x, [None] * K1, [None] * K1
    for j in reversed(range(K1)):
        posts[j], nexts[j] = jax.lax.scan(adj, lam, (d.A[j], d.lx[j]), reverse=True)
        lam = d.psi_x[j - 1] + d.Gamma[j - 1].T @ posts[j] if j > 0 else posts[j]
    return lam, tuple(nexts), tuple(posts)


def _second_order(m: _AugmentedModel, costates, curvature: bool) -> Derivatives:
    r"""The augmented model with its cost Hessians; with ``curvature`` these also get the
    dynamics' and resets' curvature weighted by the costates, :math:`\lambda_{k+1}^T
    F_{zz}` etc. (full DDP instead of iLQR's Gauss-Newton model)."""
    n = m.n
    _, nexts, posts = costates
    lxx, luu, lux = [], [], []
    for j, (step, cost, z, u) in enumerate(m.steps):
        (Hzz, _), (Huz, Huu) = jax.vmap(jax.hessian(cost, argnums=(0, 1)))(z, u)
        if curvature:
            # forward-over-forward: compiles ~35 % faster than jax.hessian's fwd-over-rev
            # for an RK4 step (benchmarks), and runs once per solve
            wf = lambda z, u, w, f=step: w[:n] @ f(z, u)  # noqa: E731
            curv = jax.vmap(jax.jacfwd(jax.jacfwd(wf, argnums=(0, 1)), argnums=(0, 1)))
            (Czz, _), (Cuz, Cuu) = curv(z, u, nexts[j])
            Hzz, Huz, Huu = Hzz + Czz, Huz + Cuz, Huu + Cuu
        lxx.append(Hzz)
        luu.append(Huu)
        lux.append(Huz)
    psi_xx = []
    for j, (rz, pz, ze) in enumerate(m.resets):
        H = jax.hessian(pz)(ze)
        if curvature:                      # posts[j + 1]: the costate just after this jump
            H = H + jax.hessian(lambda z, w=posts[j + 1]: w[:n] @ rz(z))(ze)
        psi_xx.append(H)
    return m.first._replace(lxx=tuple(lxx), luu=tuple(luu), lux=tuple(lux),
                            psi_xx=tuple(psi_xx), phi_xx=jax.hessian(m.terminal)(m.zT))


def _initial_sensitivity(problem, layout, v, data):
    """``(S, x0)``: :math:`dz_0/dv` and the initial state as a function of ``v``."""
    def x0(vv):
        return initial_state(problem, _unpack(layout, vv, data))

    return jnp.concatenate([jax.jacfwd(x0)(v), jnp.eye(v.shape[0])]), x0


class _OuterGradient(NamedTuple):
    """The envelope gradient ``g`` and what the exact Hessian reuses of its computation."""

    g: jnp.ndarray
    model: _AugmentedModel
    costates: tuple
    S: jnp.ndarray
    x0: object


def _outer_gradient(problem, layout, v, data, st: ILQRState) -> _OuterGradient:
    """:math:`dJ/dv` with the controls held fixed: the costate at the first node of the
    augmented model, mapped by :math:`dz_0/dv`."""
    m = _augmented_model(problem, layout, v, data, st.xs, st.us)
    cs = _costates(m)
    S, x0 = _initial_sensitivity(problem, layout, v, data)
    return _OuterGradient(S.T @ cs[0], m, cs, S, x0)


def _value_hessian(problem, layout, v, data, og: _OuterGradient, us, mu, curvature: bool):
    """``(H, failed)``: the ``vv`` block of the augmented value Hessian at the first node,
    i.e. the Hessian of :math:`J^*(v)` (see :func:`optimal_cost_derivatives`)."""
    n = problem.state_dim
    d = _second_order(og.model, og.costates, curvature)
    zeros = tuple(jnp.zeros_like(u) for u in us)
    *_, failed, Vz, Vzz = backward_pass(problem, _unpack(layout, v, data), d, us, zeros, mu,
                                        return_value=True)
    H = og.S.T @ Vzz @ og.S + jax.hessian(lambda vv: Vz[:n] @ og.x0(vv))(v)
    return 0.5 * (H + H.T), failed


def optimal_cost_derivatives(problem, layout, v, data, st: ILQRState, mu=0.0,
                             second_order: bool = True):
    r"""Gradient and Hessian of the optimal cost :math:`J^*(v)` in the outer variables (log
    durations, free parameters), by one backward pass of the augmented system of
    :func:`_augmented_model` at the solved trajectory.

    The Riccati recursion re-optimizes the controls (with the box QP's clamping) for a
    change of ``v``, so the ``vv`` block of the value Hessian at the first node is the
    second-order sensitivity of the optimal cost: with ``second_order`` the exact Newton
    matrix of Algorithm 1's outer problem at a converged solve (the tests check it against
    an analytic :math:`J^*(T)`), otherwise its Gauss-Newton approximation. The gradient is
    the envelope gradient (the adjoint of the fixed-control rollout, equal to
    :func:`outer_gradient`).

    Returns:
        ``(g, H, failed)``; ``failed``: some regularized :math:`Q_{uu}` was not positive
        definite (increase ``mu``).
    """
    og = _outer_gradient(problem, layout, v, data, st)
    H, failed = _value_hessian(problem, layout, v, data, og, st.us, mu, second_order)
    return og.g, H, failed


def outer_derivatives(problem, layout, v, data, st: ILQRState, opts: ILQROptions, hessian):
    r"""``(g, H, ok)`` for Algorithm 1's outer step at a solved inner state: the exact
    gradient :math:`dJ^*/dv` (the adjoint of the fixed-control rollout through the
    augmented model) and, where ``hessian`` (a traced bool: one compiled function serves
    both uses) and the layout asks for it, the exact Hessian (regularized with the inner
    solve's final mu) and whether it is usable (finite, every :math:`Q_{uu}` positive
    definite, H positive definite); otherwise ``(g, I, False)``.

    The gradient and the Hessian share one augmented model; the Hessian's terms are computed
    only at the first solve, where they start the BFGS matrix."""
    nv = v.shape[0]
    eye = jnp.eye(nv)
    if not nv:
        return jnp.zeros((0,)), eye, jnp.asarray(False)
    og = _outer_gradient(problem, layout, v, data, st)
    if not layout.exact_hessian or layout.method == "gradient":
        return og.g, eye, jnp.asarray(False)

    def exact(_):
        H, failed = _value_hessian(problem, layout, v, data, og, st.us,
                                   jnp.maximum(st.mu, opts.mu_min), True)
        finite = jnp.all(jnp.isfinite(H))
        Hs = jnp.where(finite, H, eye)
        return Hs, (~failed) & finite & (jnp.min(jnp.linalg.eigvalsh(Hs)) > 0)

    H, ok = jax.lax.cond(jnp.asarray(hessian, bool), exact, lambda _: (eye, jnp.asarray(False)),
                         None)
    return og.g, H, ok


def _safe_inv(H, ok, fallback):
    return jnp.where(ok, jnp.linalg.inv(jnp.where(ok, H, jnp.eye(H.shape[0]))), fallback)


def _first_state(layout, v, st, g, Hn, ok, nums: OuterNumbers) -> OuterState:
    """Outer state after the first inner solve; the quasi-Newton matrix starts as the inverse
    exact Hessian ``Hn`` (:func:`outer_derivatives`) where ``ok``, else as a scaled identity whose
    first step is the trust radius."""
    nv = v.shape[0]
    gmax = jnp.maximum(jnp.max(jnp.abs(g)), 1e-12) if nv else jnp.asarray(1.0)
    r0 = nums.radius_max
    Hinv = _safe_inv(Hn, ok, jnp.eye(nv) * (r0 / gmax))   # ok is False for "gradient"
    return _typed(OuterState(v, st.cost, g, Hinv, r0, st, 0, st.iteration,
                             jnp.where(st.status == int(Status.NON_FINITE),
                                       int(Status.NON_FINITE), RUNNING), jnp.inf))


class _Ops(NamedTuple):
    """The pieces of Algorithm 1's outer loop: pure (traced into the batched loop) or
    compiled one by one (the unbatched solve, which runs the loop from Python)."""

    pack: object
    inner: object
    derivatives: object
    first_state: object
    propose: object
    accept: object


def outer_init(problem, layout, data, us, opts, nums: OuterNumbers, ops=None) -> OuterState:
    """Algorithm 1, line 2 and the first inner solve at the nominal durations."""
    ops = ops or _PURE
    v = ops.pack(layout, data)
    st = ops.inner(problem, layout, v, data, us, _first_options(layout, opts, v, nums),
                   *_open_loop(problem, us))
    g, H, ok = ops.derivatives(problem, layout, v, data, st, opts, jnp.asarray(True))
    return ops.first_state(layout, v, st, g, H, ok, nums)


def _inexact(layout, opts: ILQROptions, s, nums: OuterNumbers, cost_ref) -> ILQROptions:
    """Inner options for a solve reached by the outer step ``s`` from a timing of cost
    ``cost_ref``: the solve may stop at the looser tolerance ``min(inexact_tol, |s|^2)`` once
    its cost is below ``cost_ref`` (the step will be accepted: the inner solve only lowers
    the cost further); otherwise it runs to the full ``tol``, so that a rejection is decided
    on a converged solve. Far from the optimal timing the controls are only a warm start; as
    the steps shrink the loose tolerance reaches ``tol``, and the outer loop stops only after
    a step below its own ``tol``, whose inner solve ran at the full precision.

    The paper's gradient method keeps exact inner solves: it accepts every step, so an
    inexact gradient is not caught by a cost test (with loose solves it ran to the duration
    bound on the swing)."""
    opts = opts._replace(final_gains=jnp.asarray(False))   # the outer loop needs no gains
    if layout.method == "gradient":
        return opts
    step = jnp.max(jnp.abs(s)) if s.shape[0] else jnp.asarray(0.0)
    loose = jnp.minimum(nums.inexact, step ** 2)
    return opts._replace(early_tol=jnp.where(loose > opts.tol, loose, 0.0),
                         early_below=jnp.asarray(cost_ref, jnp.float64))


def _first_options(layout, opts, v, nums):
    """The first inner solve has no cost to beat: it stops at ``inexact_tol``."""
    return _inexact(layout, opts, jnp.full(v.shape, jnp.inf), nums, jnp.inf)


def _open_loop(problem, us):
    """``(xs, L)`` that make :func:`_inner`'s warm start the open-loop rollout of ``us``."""
    n = problem.state_dim
    xs = tuple(jnp.zeros((u.shape[0] + 1, n)) for u in us)
    return xs, tuple(jnp.zeros(u.shape + (n,)) for u in us)


def _beta_of(layout, v, nums):
    nf = len(layout.free_idx)
    return nums.nominal[jnp.asarray(layout.free_idx)] / jnp.exp(v[:nf]) if nf else v[:0]


def _propose(layout, state: OuterState, nums: OuterNumbers):
    """Algorithm 1, line 7: the next durations (and free parameters), packed."""
    nf = len(layout.free_idx)
    v, g = state.v, state.grad
    if layout.method == "gradient":
        # eq. 30 on beta for the durations; plain gradient on free parameters.
        beta = _beta_of(layout, v, nums)
        tau_nom = nums.nominal[jnp.asarray(layout.free_idx)] if nf else v[:0]
        # dJ/dbeta = dJ/dlog(tau) * dlog(tau)/dbeta = g * (-1/beta)
        beta_new = beta - nums.eta * (g[:nf] * (-1.0 / beta))
        beta_lo = tau_nom / jnp.exp(nums.hi[:nf])
        beta_hi = tau_nom / jnp.exp(nums.lo[:nf])
        beta_new = jnp.clip(beta_new, beta_lo, beta_hi)
        v_new = jnp.concatenate([jnp.log(tau_nom / beta_new), v[nf:] - nums.eta * g[nf:]])
    else:
        dv = -state.Hinv @ g
        dv = dv * jnp.minimum(1.0, state.radius / jnp.maximum(jnp.max(jnp.abs(dv)), 1e-300))
        v_new = v + dv
    return jnp.clip(v_new, nums.lo, nums.hi)


def _accept(layout, state: OuterState, v_new, st, g_new, nums: OuterNumbers) -> OuterState:
    """Accept or reject the inner solve at ``v_new``; BFGS and trust-region update.

    (Recomputing the exact Hessian at every outer step instead of updating BFGS took as many
    inner iterations and more time on the swing: the inexact inner solves far from the optimum
    blur it, and J*(tau) is far from quadratic there.)"""
    v, g = state.v, state.grad
    s = v_new - v
    step = jnp.max(jnp.abs(s)) if s.shape[0] else jnp.asarray(0.0)
    finite = jnp.isfinite(st.cost)
    if layout.method == "gradient":
        accept = finite
        Hinv, radius = state.Hinv, state.radius
    else:
        accept = finite & (st.cost < state.cost)
        y = g_new - g
        sy = s @ y
        rho = 1.0 / jnp.where(sy > 1e-12, sy, 1.0)
        I = jnp.eye(s.shape[0])
        H_bfgs = (I - rho * jnp.outer(s, y)) @ state.Hinv @ (I - rho * jnp.outer(y, s)) \
            + rho * jnp.outer(s, s)
        Hinv = jnp.where(accept & (sy > 1e-12), H_bfgs, state.Hinv)
        radius = jnp.where(accept, jnp.minimum(2.0 * state.radius, nums.radius_max),
                           0.25 * jnp.minimum(state.radius, step))
    keep = lambda a, b: jax.tree_util.tree_map(  # noqa: E731
        lambda x, y: jnp.where(accept, x, y), a, b)
    it = state.iteration + 1
    small = step <= nums.tol
    if layout.method != "gradient":
        small = small | (radius <= nums.tol)
    status = jnp.where(small, int(Status.CONVERGED),
                       jnp.where(it >= nums.max_outer, int(Status.MAX_ITERATIONS), RUNNING))
    return _typed(OuterState(keep(v_new, v), keep(st.cost, state.cost), keep(g_new, g), Hinv,
                             radius, keep(st, state.inner), it,
                             state.inner_iterations + st.iteration, status, step))


def outer_step(problem, layout, data, state: OuterState, opts, nums: OuterNumbers,
               ops=None) -> OuterState:
    """One outer iteration of Algorithm 1 (line 7, then lines 4-6 at the new durations)."""
    ops = ops or _PURE
    v_new = ops.propose(layout, state, nums)
    st = ops.inner(problem, layout, v_new, data, state.inner.us,
                   _inexact(layout, opts, v_new - state.v, nums, state.cost),
                   state.inner.xs, state.inner.L)
    g_new, _, _ = ops.derivatives(problem, layout, v_new, data, st, opts, jnp.asarray(False))
    return ops.accept(layout, state, v_new, st, g_new, nums)


def outer_loop(problem, layout, data, us, opts, nums) -> OuterState:
    st = outer_init(problem, layout, data, us, opts, nums)
    return jax.lax.while_loop(lambda s: s.status == RUNNING,
                              lambda s: outer_step(problem, layout, data, s, opts, nums), st)


# The unbatched solve runs the outer loop from Python with the inner solve compiled once,
# shared by the first solve and every outer step (compiling it into both an init and a
# step function doubled the compile time).
_jit_inner = jax.jit(_inner, static_argnums=(0, 1))
_jit_pack = jax.jit(_pack, static_argnums=0)
_jit_first_state = jax.jit(_first_state, static_argnums=0)
_jit_derivatives = jax.jit(outer_derivatives, static_argnums=(0, 1))
_jit_propose = jax.jit(_propose, static_argnums=0)
_jit_accept = jax.jit(_accept, static_argnums=0)
_PURE = _Ops(_pack, _inner, outer_derivatives, _first_state, _propose, _accept)
_JITTED = _Ops(_jit_pack, _jit_inner, _jit_derivatives, _jit_first_state, _jit_propose,
               _jit_accept)


def _compile_derivatives_in_background(problem, layout, v, data, us, opts):
    """Start compiling :func:`outer_derivatives` in a thread, to overlap the inner solve's
    compilation (XLA compiles without holding the GIL). Returns the thread, or ``None`` when
    this structure was compiled before in this process. A failure here only means the
    function compiles at its first call instead."""
    key = (problem, layout, tuple(u.shape for u in us))
    if not PARALLEL_COMPILE or key in _STARTED:
        return None
    _STARTED.add(key)
    st_shape = jax.eval_shape(lambda d, u, o: ilqr_init(problem, d, u, o), data, us, opts)

    def work():
        try:
            _jit_derivatives.lower(problem, layout, v, data, st_shape, opts,
                                   jnp.asarray(True)).compile()
        except Exception:  # noqa: BLE001 - the foreground call compiles it then
            pass

    th = threading.Thread(target=work, daemon=True)
    th.start()
    return th


PARALLEL_COMPILE = True
"""Compile the outer derivatives beside the inner solve (two compilations at once)."""
_STARTED: set = set()


def _run_init(problem, layout, data, us, opts, nums):
    th = _compile_derivatives_in_background(problem, layout, _jit_pack(layout, data), data, us,
                                            opts)

    def derivatives(*args):     # wait for the background compilation, then use it
        if th is not None:
            th.join()
        return _jit_derivatives(*args)

    return outer_init(problem, layout, data, us, opts, nums,
                      _JITTED._replace(derivatives=derivatives))


def _run_step(problem, layout, data, state, opts, nums):
    return outer_step(problem, layout, data, state, opts, nums, _JITTED)


@partial(jax.jit, static_argnums=(0, 1))
def _batched_outer(problem, layout, data, us, opts, nums):
    return jax.vmap(lambda d, u: outer_loop(problem, layout, d, u, opts, nums))(data, us)


# ---------------------------------------------------------------------- public API
def _setup(problem: HybridProblem, temporal: Optional[TemporalOptions], data: ProblemData):
    t = TemporalOptions() if temporal is None else temporal
    if not isinstance(t, TemporalOptions):
        raise ValueError(f"temporal: expected stiffopt.TemporalOptions, received "
                         f"{type(t).__name__}")
    if t.method not in METHODS:
        raise ValueError(f"temporal.method: expected one of {METHODS}, received {t.method!r}")
    K1 = problem.num_phases
    free = (True,) * K1 if t.free is None else tuple(bool(b) for b in t.free)
    if len(free) != K1:
        raise ValueError(f"temporal.free: expected {K1} booleans, received {len(free)}")
    nominal = np.asarray(data.durations, dtype=float)
    if t.duration_bounds is None:
        lo, hi = nominal / 4.0, nominal * 4.0
    else:
        lo = np.broadcast_to(np.asarray(t.duration_bounds[0], dtype=float), (K1,))
        hi = np.broadcast_to(np.asarray(t.duration_bounds[1], dtype=float), (K1,))
        if np.any(~np.isfinite(lo)) or np.any(lo <= 0) or np.any(hi < lo):
            raise ValueError(f"temporal.duration_bounds: expected 0 < lo <= hi, received "
                             f"lo={lo.tolist()}, hi={hi.tolist()}")
        if np.any(nominal < lo) or np.any(nominal > hi):
            raise ValueError(f"durations: expected within temporal.duration_bounds "
                             f"[{lo.tolist()}, {hi.tolist()}], received {nominal.tolist()}")
    idx = tuple(i for i in range(K1) if free[i])
    names = tuple(t.free_params)
    if names and not isinstance(data.params, dict):
        raise ValueError("temporal.free_params: expected problem.params to be a dict, "
                         f"received {type(data.params).__name__}")
    plo, phi = [], []
    for nm in names:
        if nm not in data.params or np.ndim(data.params[nm]) != 0:
            raise ValueError(f"temporal.free_params: {nm!r} must name a scalar entry of params")
        b = t.param_bounds.get(nm, (-np.inf, np.inf))
        plo.append(float(b[0]))
        phi.append(float(b[1]))
    for nm, v in (("max_outer", t.max_outer),):
        if int(v) < 1:
            raise ValueError(f"temporal.{nm}: expected an integer >= 1, received {v}")
    for nm in ("tol", "learning_rate", "trust_radius"):
        v = float(getattr(t, nm))
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"temporal.{nm}: expected a finite number > 0, received {v}")
    if t.inexact_tol is not None and not (np.isfinite(float(t.inexact_tol))
                                          and float(t.inexact_tol) >= 0):
        raise ValueError(f"temporal.inexact_tol: expected None or a finite number >= 0, "
                         f"received {t.inexact_tol}")
    layout = _Layout(idx, names, t.method, bool(t.exact_hessian))
    nums = OuterNumbers(
        nominal=jnp.asarray(nominal),
        lo=jnp.asarray(np.concatenate([np.log(lo[list(idx)]), plo])),
        hi=jnp.asarray(np.concatenate([np.log(hi[list(idx)]), phi])),
        tol=jnp.asarray(t.tol), eta=jnp.asarray(t.learning_rate),
        radius_max=jnp.asarray(t.trust_radius), max_outer=jnp.asarray(t.max_outer),
        inexact=jnp.asarray(0.0 if t.inexact_tol is None else float(t.inexact_tol)))
    return t, layout, nums


def solve_spatiotemporal(problem: HybridProblem, u_init=None, *,
                         temporal: Optional[TemporalOptions] = None,
                         options: Optional[ILQROptions] = None, durations=None, params=None,
                         verbose: bool = False, progress=None):
    """Algorithm 1: optimize controls, switching instants and final time together.

    Args:
        problem: the :class:`~stiffopt.HybridProblem` (nominal durations are the start).
        u_init: initial control guess.
        temporal: :class:`TemporalOptions` (method, free durations, bounds, ...).
        options: :class:`~stiffopt.ILQROptions` of the inner solves.
        durations, params: override the problem's nominal durations / parameters.
        verbose: print one line per outer iteration.
        progress: ``True`` for a tqdm progress bar over outer iterations, a callable
            ``progress(outer_state)`` called after each iteration, or ``None`` for the module
            default :data:`SHOW_PROGRESS`.

    Returns:
        :class:`~stiffopt.Solution` with ``durations``, ``beta`` (eq. 29) and the feedback
        law at the optimal timing; ``history`` has one entry per outer iteration.
    """
    options = check_options(options)
    data = problem.data(durations=durations, params=params)
    t, layout, nums = _setup(problem, temporal, data)
    data = data._replace(params=_floatify(data.params, layout.param_names))
    opts = traced_options(options)
    us = initial_controls(problem, u_init)
    t0 = time.perf_counter()
    history = []
    if verbose:
        print(f"{'outer':>5} {'cost':>14} {'step':>9} {'inner':>6}  durations [s]"
              + ("  params" if layout.param_names else ""))
    progress = SHOW_PROGRESS if progress is None else progress
    bar = None
    if progress is True and not verbose:
        from tqdm.auto import tqdm
        bar = tqdm(total=t.max_outer, desc="temporal optimization", unit="outer", leave=False)

    def report(st):
        history.append(_hist(layout, st, data))
        if verbose:
            _print_row(layout, st, data)
        if len(history) == 1:
            return
        if bar is not None:
            bar.update(1)
            bar.set_postfix(J=f"{float(st.cost):.5g}", inner=int(st.inner_iterations))
        elif callable(progress):
            progress(st)

    try:
        st, status = _drive(problem, layout, data, us, opts, nums, report)
    finally:
        if bar is not None:
            bar.close()
    final = _unpack(layout, st.v, data)
    inner_status = Status(int(st.inner.status)) if int(st.inner.status) != RUNNING \
        else Status.MAX_ITERATIONS
    if status == Status.CONVERGED and inner_status != Status.CONVERGED:
        status = inner_status
    beta = np.asarray(nums.nominal) / np.asarray(final.durations)
    info = {"solve_time_s": time.perf_counter() - t0, "options": options._asdict(),
            "temporal": _temporal_dict(t), "outer_iterations": int(st.iteration),
            "inner_status": inner_status.name, "integrator": problem.integrator,
            "num_steps": list(problem.num_steps),
            "gradient": np.asarray(st.grad).tolist()}
    return make_solution(problem, final, _final_gains(problem, layout, data, st, opts), options,
                         status, history, beta=beta, info=info,
                         iterations=int(st.inner_iterations))


def _final_gains(problem, layout, data, st: OuterState, opts) -> ILQRState:
    """The kept inner state with the feedback gains at its own trajectory: the compiled inner
    solve with ``max_iter = 0`` and ``final_gains`` (no code of its own to compile)."""
    if int(st.inner.status) == int(Status.NON_FINITE):
        return st.inner
    gains_only = opts._replace(max_iter=jnp.zeros_like(opts.max_iter),
                               final_gains=jnp.asarray(True))
    us = st.inner.us
    fin = _jit_inner(problem, layout, st.v, data, us, gains_only, *_open_loop(problem, us))
    return st.inner._replace(l=fin.l, L=fin.L)


def _drive(problem, layout, data, us, opts, nums, report=None):
    """Algorithm 1's outer loop run from Python over the compiled pieces; ``report(state)``
    after the first solve and each outer step. Returns the final :class:`OuterState` and
    its status (``INTERRUPTED`` on Ctrl-C, with the best state so far)."""
    st = _run_init(problem, layout, data, us, opts, nums)
    if report is not None:
        report(st)
    status = None if int(st.status) == RUNNING else Status(int(st.status))
    try:
        while status is None:
            st = _run_step(problem, layout, data, st, opts, nums)
            if report is not None:
                report(st)
            if int(st.status) != RUNNING:
                status = Status(int(st.status))
    except KeyboardInterrupt:
        status = Status.INTERRUPTED
    return st, status


BATCH_MODES = ("auto", "vmap", "loop")


def solve_spatiotemporal_batch(problem: HybridProblem, data_batch: ProblemData, u_init_batch,
                               *, temporal: Optional[TemporalOptions] = None,
                               options: Optional[ILQROptions] = None, mode: str = "auto"):
    """Algorithm 1 over a batch of :class:`~stiffopt.ProblemData` (e.g. a sweep of targets).

    Args:
        data_batch: ProblemData whose leaves have a leading batch axis ``B``.
        u_init_batch: per phase ``(B, N_j, m)`` initial controls.
        mode: ``"vmap"`` runs the whole algorithm ``vmap``-ed, one compiled program for the
            batch (for accelerators); ``"loop"`` solves the elements one after another with
            the unbatched solver's compiled code; ``"auto"`` (default) is ``"vmap"`` on an
            accelerator and ``"loop"`` on a CPU. On a CPU the batched program is slower than
            the loop: every element runs until the slowest one has finished, and the box QP
            and line-search branches run for all elements (31 swing targets on 2 cores:
            benchmarks/RESULTS.md).

    Returns:
        the batched final :class:`OuterState` (``.v``, ``.cost``, ``.inner.xs``, ...) and
        the ``(B, K+1)`` durations.
    """
    options = check_options(options)
    if mode not in BATCH_MODES:
        raise ValueError(f"mode: expected one of {BATCH_MODES}, received {mode!r}")
    if mode == "auto":
        mode = "loop" if jax.default_backend() == "cpu" else "vmap"
    first = jax.tree_util.tree_map(lambda a: a[0], data_batch)
    t, layout, nums = _setup(problem, temporal, first)
    opts = traced_options(options)
    if mode == "vmap":
        st = _batched_outer(problem, layout, data_batch, tuple(u_init_batch), opts, nums)
    else:
        B = jax.tree_util.tree_leaves(data_batch)[0].shape[0]
        one = []
        for b in range(B):
            pick = lambda t, b=b: jax.tree_util.tree_map(lambda a: a[b], t)  # noqa: E731
            st_b, status = _drive(problem, layout, pick(data_batch),
                                  tuple(pick(u) for u in u_init_batch), opts, nums)
            if status == Status.INTERRUPTED:
                raise KeyboardInterrupt
            one.append(st_b)
        st = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *one)
    durs = jax.vmap(lambda v, d: _unpack(layout, v, d).durations)(st.v, data_batch)
    return st, np.asarray(durs)


def _floatify(params, names):
    if not names:
        return params
    p = dict(params)
    for nm in names:
        p[nm] = jnp.asarray(p[nm], dtype=jnp.float64)
    return p


def _temporal_dict(t: TemporalOptions) -> dict:
    return {"method": t.method, "free": None if t.free is None else list(t.free),
            "duration_bounds": None if t.duration_bounds is None else
            [np.asarray(b).tolist() for b in t.duration_bounds],
            "free_params": list(t.free_params), "max_outer": t.max_outer, "tol": t.tol,
            "learning_rate": t.learning_rate, "trust_radius": t.trust_radius,
            "inexact_tol": t.inexact_tol, "exact_hessian": t.exact_hessian}


def _hist(layout, st: OuterState, data) -> dict:
    d = _unpack(layout, st.v, data)
    h = {"outer": int(st.iteration), "cost": float(st.cost),
         "durations": np.asarray(d.durations).tolist(), "step": float(st.step),
         "inner_iterations": int(st.inner_iterations)}
    for nm in layout.param_names:
        h[nm] = float(d.params[nm])
    return h


def _print_row(layout, st, data):
    h = _hist(layout, st, data)
    extra = "  " + " ".join(f"{nm}={h[nm]:.5f}" for nm in layout.param_names) \
        if layout.param_names else ""
    print(f"{h['outer']:5d} {h['cost']:14.8g} {h['step']:9.2e} {h['inner_iterations']:6d}  "
          + " ".join(f"{x:.5f}" for x in h["durations"]) + extra)
