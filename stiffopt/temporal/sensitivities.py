r"""Exact sensitivities of the optimal cost to the outer variables (beyond eq. 30).

Gradient: :math:`\nabla_v J` is the exact derivative of the discretized rollout cost
with respect to the outer variables ``v`` (:mod:`~stiffopt.temporal.variables`), **holding
the control sequence fixed** (open loop), computed by the adjoint recursion of the augmented
model below (autodiff Jacobians of every step, cost and reset with respect to state and
outer variables; :func:`outer_gradient`, reverse mode through the rollout, is the
independent check in the tests).
Why: at a converged inner solution :math:`U^*(\tau)`, :math:`\partial J/\partial U = 0`
(or satisfies the KKT conditions of the control box), so by the envelope theorem
:math:`dJ^*/d\tau = \partial J(U^*, \tau)/\partial\tau`: the open-loop partial derivative
*is* the exact gradient of the optimal cost :math:`J^*(\tau)`. Holding the feedback policy
fixed instead gives the same value at convergence but costs an extra closed-loop
differentiation. The same argument gives exact gradients for optimized static parameters
(e.g. the constant pre-tension command of Sect. 4.4).

Second derivatives: :func:`optimal_cost_derivatives` gives the exact Hessian of
:math:`J^*(v)`: the outer variables become constant extra states, :math:`z = (x, v)`, and
one Riccati pass of this augmented system, with the dynamics' and resets' curvature
weighted by the costates (full DDP rather than iLQR's Gauss-Newton model), re-optimizes the
controls for a change of ``v``; the ``vv`` block of the value Hessian at the first node is
:math:`d^2J^*/dv^2` (the Schur complement of the whole Newton system). The tests check it
against an analytic :math:`J^*(T)` and against differences of the envelope gradient across
a switch.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..hybrid import initial_state, total_cost
from ..phases import phase_models
from ..ilqr import Derivatives, ILQROptions, ILQRState, backward_pass
from ..riccati import mu_unit
from .variables import OuterVariables, unpack

def outer_gradient(problem, variables, v, data, us):
    """Exact :math:`dJ/dv` with the controls held fixed (envelope theorem, see module doc)."""
    return jax.grad(lambda vv: total_cost(problem, unpack(variables, vv, data), us))(v)



class _AugmentedModel(NamedTuple):
    """First-order local model of the augmented system ``z = (x, v)`` and the functions its
    second-order terms are taken of (see :func:`_augmented_model`)."""

    first: Derivatives   # A, B, lx, lu, Gamma, psi_x, phi_x; the Hessian fields are None
    steps: tuple         # per phase: (step(z, u), cost(z, u), z nodes, controls)
    resets: tuple        # per transition: (reset(z), via(z), z at the switch)
    terminal: object     # terminal(z), with the duration cost
    zT: jnp.ndarray
    n: int               # state dimension (the first n entries of z)


def _augmented_model(problem, variables: OuterVariables, v, data, xs, us) -> _AugmentedModel:
    r"""Local models of the problem with the outer variables as constant extra states,
    :math:`z = (x, v)`, :math:`v_{k+1} = v_k`: every step, cost, reset and via point
    depends on ``v`` through :math:`\Delta t_j(v)` and the free parameters: the phase models
    (:func:`stiffopt.phases.phase_models`) at ``v``."""
    n, nv = problem.state_dim, v.shape[0]
    eye_v = jnp.eye(nv)

    def models_at(vv):      # the phase models at the outer variables vv
        return phase_models(problem, unpack(variables, vv, data))

    def block(Jx, Jv):  # [[Jx, Jv], [0, I]] for one node
        top = jnp.concatenate([Jx, Jv], axis=1)
        return jnp.concatenate([top, jnp.concatenate([jnp.zeros((nv, n)), eye_v], axis=1)])

    steps, A, B, lx, lu = [], [], [], [], []
    for j in range(problem.num_phases):
        def step(z, u, j=j):
            return models_at(z[n:])[j].step(z[:n], u)

        def cost(z, u, j=j):
            return models_at(z[n:])[j].cost(z[:n], u)

        z = jnp.concatenate([xs[j][:-1], jnp.broadcast_to(v, (xs[j].shape[0] - 1, nv))], axis=1)
        Fz, Fu = jax.vmap(jax.jacfwd(step, argnums=(0, 1)))(z, us[j])
        A.append(jax.vmap(block)(Fz[:, :, :n], Fz[:, :, n:]))
        B.append(jnp.concatenate([Fu, jnp.zeros((Fu.shape[0], nv, Fu.shape[2]))], axis=1))
        gz, gu = jax.vmap(jax.grad(cost, argnums=(0, 1)))(z, us[j])
        lx.append(gz)
        lu.append(gu)
        steps.append((step, cost, z, us[j]))
    resets, Gamma, psi_x = [], [], []
    for j in range(1, problem.num_phases):      # the switch into phase j
        rz = lambda z, j=j: models_at(z[n:])[j].enter(z[:n])  # noqa: E731
        ze = jnp.concatenate([xs[j - 1][-1], v])
        Gz = jax.jacfwd(rz)(ze)
        Gamma.append(block(Gz[:, :n], Gz[:, n:]))
        pz = lambda z, j=j: models_at(z[n:])[j].via(z[:n])  # noqa: E731
        psi_x.append(jax.grad(pz)(ze))
        resets.append((rz, pz, ze))

    def terminal(z):
        d = unpack(variables, z[n:], data)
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


def _cross_only(H, n):
    """``H`` with its ``x``-``x`` block zeroed (the entries that involve ``v`` kept)."""
    keep = jnp.ones(H.shape, bool).at[:n, :n].set(False)
    return jnp.where(keep, H, 0.0)


REVERSE_HESSIAN_FROM = 14
"""The costate-weighted curvature of a step (:func:`_second_order`) is taken
forward-over-reverse (``jax.hessian``: one reverse pass per input direction) from this many
inputs ``dim z + dim u`` on, forward-over-forward (``jacfwd(jacfwd)``: a second-order
tangent per pair of directions) below. Measured at runtime on the 2-core AMD CPU (session
21, compiled, exact Hessian of :math:`J^*` with its two Riccati passes): the swing (11
inputs) 0.21 s either way; the multi-swing at 10 ms (13 inputs) 114-122 against 172-208
ms; a two-cycle hopping re-plan (18 inputs) 25 against 50 ms. Forward-over-forward
compiles faster (the swing's derivatives 10.4 against 12.6 s, the multi-swing's 38 against
44 s). Why 14, not 12: the two modes differ by rounding, and the multi-swing's temporal
optimization (the robustness study's plan, ``robustness_brachiation.multiswing_plan``) ended at J
39.802 forward-over-reverse against 39.783 (IPOPT's optimum at that step) before, so the
multi-swing keeps forward-over-forward and its results; the hopper (16 inputs in the
paper's cycle, 18 in a two-cycle re-plan) gains."""


def _hessian_of(f, inputs: int, argnums):
    """The Hessian of the scalar ``f`` in ``argnums`` (see :data:`REVERSE_HESSIAN_FROM`)."""
    if inputs >= REVERSE_HESSIAN_FROM:
        return jax.hessian(f, argnums=argnums)
    return jax.jacfwd(jax.jacfwd(f, argnums=argnums), argnums=argnums)


def _second_order(m: _AugmentedModel, costates, curvature) -> Derivatives:
    r"""The augmented model with its cost Hessians; with ``curvature`` these also get the
    dynamics' and resets' curvature weighted by the costates, :math:`\lambda_{k+1}^T
    F_{zz}` etc. (full DDP instead of iLQR's Gauss-Newton model); with ``curvature =
    "outer"`` only its terms that involve ``v`` (:math:`\lambda^T F_{xv}, \lambda^T
    F_{uv}, \lambda^T F_{vv}`): the control block stays iLQR's positive semidefinite
    Gauss-Newton model (:func:`newton_corrected_gradient`)."""
    n = m.n
    _, nexts, posts = costates
    lxx, luu, lux = [], [], []
    for j, (step, cost, z, u) in enumerate(m.steps):
        (Hzz, _), (Huz, Huu) = jax.vmap(jax.hessian(cost, argnums=(0, 1)))(z, u)
        wf = lambda z, u, w, f=step: w[:n] @ f(z, u)  # noqa: E731
        if curvature == "outer":
            # d/dv of the costate-weighted gradient: nv forward directions per node
            def cross(z, u, w, wf=wf):
                grad_v = lambda vv: jax.grad(wf, argnums=(0, 1))(  # noqa: E731
                    jnp.concatenate([z[:n], vv]), u, w)
                Dz, Du = jax.jacfwd(grad_v)(z[n:])
                Czz = jnp.zeros((z.shape[0],) * 2).at[:, n:].set(Dz).at[n:, :n].set(
                    Dz[:n].T)
                return Czz, jnp.zeros((u.shape[0], z.shape[0])).at[:, n:].set(Du)
            Czz, Cuz = jax.vmap(cross)(z, u, nexts[j])
            Hzz, Huz = Hzz + Czz, Huz + Cuz
        elif curvature:
            curv = jax.vmap(_hessian_of(wf, z.shape[1] + u.shape[1], argnums=(0, 1)))
            (Czz, _), (Cuz, Cuu) = curv(z, u, nexts[j])
            Hzz, Huz, Huu = Hzz + Czz, Huz + Cuz, Huu + Cuu
        lxx.append(Hzz)
        luu.append(Huu)
        lux.append(Huz)
    psi_xx = []
    for j, (rz, pz, ze) in enumerate(m.resets):
        H = jax.hessian(pz)(ze)
        if curvature:                      # posts[j + 1]: the costate just after this jump
            C = jax.hessian(lambda z, w=posts[j + 1]: w[:n] @ rz(z))(ze)
            H = H + (_cross_only(C, n) if curvature == "outer" else C)
        psi_xx.append(H)
    return m.first._replace(lxx=tuple(lxx), luu=tuple(luu), lux=tuple(lux),
                            psi_xx=tuple(psi_xx), phi_xx=jax.hessian(m.terminal)(m.zT))


def _initial_sensitivity(problem, variables, v, data):
    """``(S, x0)``: :math:`dz_0/dv` and the initial state as a function of ``v``."""
    def x0(vv):
        return initial_state(problem, unpack(variables, vv, data))

    return jnp.concatenate([jax.jacfwd(x0)(v), jnp.eye(v.shape[0])]), x0


class _OuterGradient(NamedTuple):
    """The envelope gradient ``g`` and what the exact Hessian reuses of its computation."""

    g: jnp.ndarray
    model: _AugmentedModel
    costates: tuple
    S: jnp.ndarray
    x0: object


def _outer_gradient(problem, variables, v, data, st: ILQRState) -> _OuterGradient:
    """:math:`dJ/dv` with the controls held fixed: the costate at the first node of the
    augmented model, mapped by :math:`dz_0/dv`."""
    m = _augmented_model(problem, variables, v, data, st.xs, st.us)
    costates = _costates(m)
    S, x0 = _initial_sensitivity(problem, variables, v, data)
    return _OuterGradient(S.T @ costates[0], m, costates, S, x0)


def _floored_pass(problem, data, d, us, mu, options):
    """The backward pass of the model ``d`` (with the value at the first node) at
    ``max(mu, options.mu_min * unit)``: the unit is the inner schedule's
    (:func:`~stiffopt.riccati.mu_unit`, the curvature of :math:`Q_{uu}` along the step of a
    first pass at ``mu`` where ``options.mu_relative``), so that the floor scales with the
    cost as the inner solve's does. Both trips run one traced pass (``fori_loop``): the
    augmented pass compiles once.

    Returns:
        ``(out, mu)``: :func:`~stiffopt.riccati.backward_pass`'s output with
        ``return_value`` and the mu it ran at."""
    zeros = tuple(jnp.zeros_like(u) for u in us)

    def run(m):
        return backward_pass(problem, data, d, us, zeros, m, return_value=True)

    def trip(i, c):
        m, _ = c
        out = run(m)
        floored = jnp.maximum(mu, options.mu_min * mu_unit(options, out[0], out[3]))
        return jnp.where(i == 0, floored, m), out

    mu = jnp.asarray(mu, jnp.float64)
    dummy = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype),
                                   jax.eval_shape(run, mu))
    m, out = jax.lax.fori_loop(0, 2, trip, (mu, dummy))
    return out, m


def _value_hessian(problem, variables, v, data, adjoint: _OuterGradient, us, mu,
                   curvature: bool, mu_floor=None):
    """``(H, failed)``: the ``vv`` block of the augmented value Hessian at the first node,
    i.e. the Hessian of :math:`J^*(v)` (see :func:`optimal_cost_derivatives`).

    With ``mu_floor = options`` (:class:`~stiffopt.ILQROptions`) the regularization is
    ``max(mu, options.mu_min * unit)``, the unit that of the inner solve's schedule
    (:func:`~stiffopt.riccati.mu_unit`: the :func:`~stiffopt.riccati.curvature` of
    :math:`Q_{uu}` along the step of a first pass at ``mu`` where ``options.mu_relative``,
    else 1), so that the floor scales with the cost as the inner solve's does."""
    n = problem.state_dim
    d = _second_order(adjoint.model, adjoint.costates, curvature)
    dd = unpack(variables, v, data)
    if mu_floor is not None:
        (*_, failed, Vz, Vzz), _ = _floored_pass(problem, dd, d, us, mu, mu_floor)
    else:
        zeros = tuple(jnp.zeros_like(u) for u in us)
        *_, failed, Vz, Vzz = backward_pass(problem, dd, d, us, zeros, mu, return_value=True)
    H = adjoint.S.T @ Vzz @ adjoint.S + jax.hessian(lambda vv: Vz[:n] @ adjoint.x0(vv))(v)
    return 0.5 * (H + H.T), failed


def optimal_cost_derivatives(problem, variables, v, data, st: ILQRState, mu=0.0,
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
    adjoint = _outer_gradient(problem, variables, v, data, st)
    H, failed = _value_hessian(problem, variables, v, data, adjoint, st.us, mu, second_order)
    return adjoint.g, H, failed


def newton_corrected_gradient(problem, variables, v, data, adjoint: _OuterGradient, us, mu,
                              options: ILQROptions):
    r"""The gradient of :math:`J^*(v)` from an inexact inner solve, corrected to first order
    in its control error (issue 15 item 3).

    The envelope gradient :math:`g = \partial J / \partial v` at controls :math:`U` a
    distance :math:`\delta U` from the inner optimum is off by :math:`J_{vU} \delta U`,
    which can dwarf :math:`g` itself (the acrobot, free T: :math:`g = +54` at a solve
    stopped at a stationarity measure of 2e-6 |J|, -8.6 at 1e-8, -12.84 at 6e-13; the
    finite difference of :math:`J^*` is -12.5). One Riccati pass of the augmented system
    :math:`z = (x, v)` (iLQR's Gauss-Newton model for the controls, the costate-weighted
    curvature of the dynamics only in the terms that involve ``v``, :func:`_second_order`
    with ``"outer"``; the box QP's clamping; regularized as the inner solve's last pass,
    floored as :func:`_floored_pass`) re-optimizes the controls for a change of ``v`` as well
    as for the remaining :math:`\delta U`: its value gradient at the first node, mapped by
    :math:`dz_0/dv`, is :math:`g - J_{vU} J_{UU}^{-1} \nabla_U J`, which is the envelope
    gradient at a converged solve and leaves an error of second order in :math:`\delta U`
    elsewhere (tests/test_temporal_accuracy.py; the acrobot at the end of its outer loop:
    -1.91 where the envelope gradient says -8.35 and a tight solve -2.05). Where that pass is
    not positive definite or not finite, ``g``.

    Returns:
        ``(g, ok)``: ``(nv,)`` the corrected gradient, and ``()`` whether it is (``False``:
        the envelope gradient; counted in ``Solution.info["uncorrected_gradients"]``: the
        swing 0.46 -> 0.36 m, 6 of its 10 outer gradients, session 37).
    """
    d = _second_order(adjoint.model, adjoint.costates, "outer")
    (*_, failed, Vz, _), _ = _floored_pass(problem, unpack(variables, v, data), d, us, mu,
                                           options)
    g = adjoint.S.T @ Vz
    ok = (~failed) & jnp.all(jnp.isfinite(g))
    return jnp.where(ok, g, adjoint.g), ok


def outer_derivatives(problem, variables, exact_hessian: bool, v, data, st: ILQRState,
                      opts: ILQROptions, hessian, corrected: bool = False):
    r"""``(g, H, ok, corrected)`` for Algorithm 1's outer step at a solved inner state: the exact
    gradient :math:`dJ^*/dv` (the adjoint of the fixed-control rollout through the
    augmented model; with the static ``corrected``, as the outer loop asks, corrected for
    the inner solve's remaining control error, :func:`newton_corrected_gradient`) and,
    where ``hessian`` (a traced bool: one compiled function serves both uses) and the static
    ``exact_hessian`` (the update rule's choice) ask for it, the exact Hessian (regularized
    with the inner solve's final mu, floored at ``mu_min`` in the units of the inner
    schedule, :func:`_value_hessian`) and whether it is usable (finite, every
    :math:`Q_{uu}` positive definite, H positive definite); otherwise ``(g, I, False,
    corrected)``. ``corrected``: ``False`` only where the correction was asked for and its pass failed
    (``g`` is then the envelope gradient).

    The gradient and the Hessian share one augmented model; the Hessian's terms are computed
    only at the first solve and at the outer loop's restarts, where they start the BFGS
    matrix."""
    nv = v.shape[0]
    eye = jnp.eye(nv)
    if not nv:
        return jnp.zeros((0,)), eye, jnp.asarray(False), jnp.asarray(True)
    adjoint = _outer_gradient(problem, variables, v, data, st)
    g, g_ok = newton_corrected_gradient(problem, variables, v, data, adjoint, st.us, st.mu,
                                        opts) if corrected else (adjoint.g, jnp.asarray(True))
    if not exact_hessian:
        return g, eye, jnp.asarray(False), g_ok

    def exact(_):
        H, failed = _value_hessian(problem, variables, v, data, adjoint, st.us, st.mu, True,
                                   mu_floor=opts)
        finite = jnp.all(jnp.isfinite(H))
        Hs = jnp.where(finite, H, eye)
        return Hs, (~failed) & finite & (jnp.min(jnp.linalg.eigvalsh(Hs)) > 0)

    H, ok = jax.lax.cond(jnp.asarray(hessian, bool), exact, lambda _: (eye, jnp.asarray(False)),
                         None)
    return g, H, ok, g_ok



jit_outer_derivatives = jax.jit(outer_derivatives, static_argnums=(0, 1, 2),
                                static_argnames=("corrected",))
"""One compiled function for the first solve (with the Hessian) and every outer step."""
