r"""The backward pass of iLQR with jumps (paper eqs. 20-26), single or multiple shooting.

:func:`backward_pass` runs the Riccati recursion phase by phase from the terminal cost, with
the jump update :math:`V_x^- = \psi_x + \Gamma^T V_x^+`, :math:`V_{xx}^- = \psi_{xx} +
\Gamma^T V_{xx}^+ \Gamma` at each switch (eqs. 25-26). The minimization over
:math:`\delta u_k` is the box-constrained QP of control-limited DDP (Tassa et al. 2014), so
that the new controls respect :math:`u_{min} \le u \le u_{max}`; feedback gains of clamped
controls are 0. :math:`H = Q_{uu}` is regularized as :math:`H + \mu I` (and/or
:math:`\mu B^T B`) by the caller's schedule.

Multiple shooting (FDDP, Mastalli et al. 2020; :mod:`stiffopt.phases` defines the gaps):
where the local model carries gaps (``Derivatives.gaps``), the linearized dynamics are
:math:`\delta x_{k+1} = A_k \delta x_k + B_k \delta u_k + \bar f_{k+1}`, so the value
gradient at every node is shifted by the gap that arrives there before it is used,
:math:`V_x \leftarrow V_x + V_{xx} \bar f` (at the nodes inside a phase, at each phase's
first node before the jump update, and at the initial state). The pass then also returns
the gap terms of FDDP's expected improvement (:func:`stiffopt.phases.expected_reduction`):
:math:`G_1 = -\sum V_x^T \bar f` (with the shifted :math:`V_x`), :math:`G_2 = \sum \bar
f^T V_{xx} \bar f` over the nodes and, per node, :math:`V_{xx} \bar f`. Without gaps none
of this is traced: the single-shooting pass is the same computation as before multiple
shooting existed.

:func:`curvature` measures the scale of :math:`Q_{uu}` from a pass's own output, the unit of
the scale-free regularization schedule of :mod:`stiffopt.ilqr`; :func:`regularized_backward`
runs that schedule's growth of :math:`\mu` around the pass, and :func:`stationarity` is the
measure of its termination tests.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .boxqp import box_qp, masked_inverse_apply
from .linalg import cholesky, cholesky_solve, mm

UNROLL = 1  # lax.scan unrolling: 4 compiled 40 % slower and ran no faster (benchmarks, CPU)


def _shift_by_gap(carry, gap):
    """The value at a node whose incoming gap is ``gap``: :math:`V_x + V_{xx} \bar f`, with
    the gap terms of the expected change accumulated (module docstring)."""
    Vx, Vxx, dV1, dV2, failed, G1, G2 = carry
    w = mm(Vxx, gap)
    Vx = Vx + w
    return (Vx, Vxx, dV1, dV2, failed, G1 - mm(Vx, gap), G2 + mm(gap, w)), w


def backward_pass(problem, data, d, us, l_prev, mu, options_reg=(1.0, 0.0),
                  return_value: bool = False):
    """Riccati recursion with jumps (eqs. 20-26) and the box-QP control step.

    Args:
        d: the local model (:class:`~stiffopt.phases.Derivatives`); with ``d.gaps`` (per
            phase ``(N_j+1, n)``) the multiple-shooting pass of the module docstring.
        us: per phase ``(N_j, m)`` nominal controls; l_prev: the previous feedforward (the
            box QP's warm start); mu: ``()`` regularization;
        options_reg: weights of the control- and state-space regularization.

    Returns:
        ``(l, L, dV1, dV2, failed)``: per-phase feedforward ``(N_j, m)`` and gains
        ``(N_j, m, n)``, the linear and quadratic terms of the expected cost change
        :math:`\\Delta J(\\alpha) = \\alpha\\, dV_1 + \\alpha^2 dV_2` of the control step, and
        whether some :math:`Q_{uu} + \\mu I` was not positive definite. With gaps also
        ``(G1, G2, w)``: the gap terms and per phase the ``(N_j+1, n)`` products
        :math:`V_{xx} \\bar f` at the nodes. With ``return_value`` also the value function's
        gradient and Hessian at the first node, ``(Vx, Vxx)``.
    """
    m = problem.control_dim
    eye = jnp.eye(m)
    gaps = getattr(d, "gaps", None)

    def step(carry, inp):
        w = None
        if gaps is not None:     # the gap arriving at node k+1 shifts its value gradient
            carry, w = _shift_by_gap(carry, inp[-1])
        Vx, Vxx, dV1, dV2, failed = carry[:5]
        A, B, lx, lu, lxx, luu, lux, u, lp = inp[:9]
        At, Bt = A.T, B.T
        VA, VB = mm(Vxx, A), mm(Vxx, B)
        Qx = lx + mm(At, Vx)
        Qu = lu + mm(Bt, Vx)
        Qxx = lxx + mm(At, VA)
        Quu = luu + mm(Bt, VB)
        Qux = lux + mm(Bt, VA)
        # Regularization (Tassa et al. 2012): control-space mu*I and/or state-space
        # mu*B'B in H with mu*B'A in G (equivalent to V_xx + mu*I in the Q terms).
        H = 0.5 * (Quu + Quu.T) + mu * (options_reg[0] * eye + options_reg[1] * mm(Bt, B))
        Qux_r = Qux + mu * options_reg[1] * mm(Bt, A)
        # Unconstrained step and gains from one factorization, H [k K] = -[Qu Qux];
        # the box QP runs only where k leaves the control box.
        chol = cholesky(H)
        bad = ~jnp.all(jnp.isfinite(jnp.diagonal(chol)))
        H = jnp.where(bad, eye, H)
        chol = jnp.where(bad, eye, chol)
        z = -cholesky_solve(chol, jnp.concatenate([Qu[:, None], Qux_r], axis=1))
        lo, hi = data.u_min - u, data.u_max - u
        inside = jnp.all((z[:, 0] >= lo) & (z[:, 0] <= hi))

        def clamped(_):
            sol = box_qp(H, Qu, lo, hi, lp)
            return sol.x, -masked_inverse_apply(H, sol.free, Qux_r)

        k, K = jax.lax.cond(inside, lambda _: (z[:, 0], z[:, 1:]), clamped, None)
        Kt, Quu_k = K.T, mm(Quu, k)
        Vx = Qx + mm(Kt, Quu_k) + mm(Kt, Qu) + mm(Qux.T, k)          # eq. 21
        Vxx = Qxx + mm(Kt, mm(Quu, K)) + mm(Kt, Qux) + mm(Qux.T, K)   # eq. 20
        Vxx = 0.5 * (Vxx + Vxx.T)
        new = (Vx, Vxx, dV1 + mm(k, Qu), dV2 + 0.5 * mm(k, Quu_k), failed | bad) + carry[5:]
        return new, ((k, K) if w is None else (k, K, w))

    carry = (d.phi_x, d.phi_xx, jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(False))
    if gaps is not None:
        carry = carry + (jnp.asarray(0.0), jnp.asarray(0.0))
    K1 = problem.num_phases
    ls, Ls, ws = [None] * K1, [None] * K1, [None] * K1
    for j in reversed(range(K1)):
        inp = (d.A[j], d.B[j], d.lx[j], d.lu[j], d.lxx[j], d.luu[j], d.lux[j], us[j], l_prev[j])
        if gaps is not None:
            inp = inp + (gaps[j][1:],)
        carry, out = jax.lax.scan(step, carry, inp, reverse=True, unroll=UNROLL)
        ls[j], Ls[j] = out[0], out[1]
        if gaps is not None:     # the gap into the phase's first node (reset or x0)
            carry, w0 = _shift_by_gap(carry, gaps[j][0])
            ws[j] = jnp.concatenate([w0[None], out[2]], axis=0)
        if j > 0:  # jump update at the switch k_j (eqs. 25-26)
            Vx, Vxx = carry[:2]
            G = d.Gamma[j - 1]
            Vx = d.psi_x[j - 1] + G.T @ Vx
            Vxx = d.psi_xx[j - 1] + G.T @ Vxx @ G
            carry = (Vx, 0.5 * (Vxx + Vxx.T)) + carry[2:]
    Vx, Vxx, dV1, dV2, failed = carry[:5]
    if problem.free_initial:    # the step of the free first-state components
        step, dV1, dV2, bad = _free_first_step(problem, data, d, Vx, Vxx, l_prev[-1].step,
                                               mu, dV1, dV2)
        ls.append(step)
        failed = failed | bad
    out = (tuple(ls), tuple(Ls), dV1, dV2, failed)
    if gaps is not None:
        out = out + ((carry[5], carry[6], tuple(ws)),)
    if return_value:
        return out + (Vx, Vxx)
    return out


def _free_first_step(problem, data, d, Vx, Vxx, warm, mu, dV1, dV2):
    r"""The step of the free first-state components ``f`` (``problem.free_initial``):
    the minimizer of the value function's quadratic model at the first node over them,
    :math:`\min_s V_f^T s + \frac12 s^T (V_{ff} + \mu I) s` within ``data.free_lo -
    z_f``, ``data.free_hi - z_f`` (the box QP), and its terms of the expected change
    (:math:`dV_1 \mathrel{+}= V_f^T s`, :math:`dV_2 \mathrel{+}= \frac12 s^T V_{ff} s`): the
    first node's state is then one more decision of the pass, as in parameterized DDP.
    The block is made positive definite on its own (its eigenvalues replaced by their
    absolute values, at least :data:`FREE_FLOOR` times the largest, plus ``mu``): an
    indefinite :math:`V_{ff}` (the pendulum's free T from its zero start) then does not
    drive the controls' regularization up, which had held them to gradient steps for a
    thousand iterations (measured). Returns ``(s, dV1, dV2, bad)``, ``bad`` where the block
    is not finite, or zero at ``mu = 0`` (a parameter the cost does not see yet: the
    schedule raises mu and the step is then a damped gradient step)."""
    f = jnp.asarray(problem.free_initial)
    g, H = Vx[f], Vxx[f[:, None], f[None, :]]
    nf = f.shape[0]
    H = 0.5 * (H + H.T)
    # the block's own modification: negative curvatures mirrored (|H|, a few components:
    # one eigendecomposition), so that an indefinite V_ff does not raise the controls' mu
    ev, Q = jnp.linalg.eigh(H)
    big = jnp.max(jnp.abs(ev))
    ev = jnp.maximum(jnp.abs(ev), FREE_FLOOR * big)
    Hr = (Q * ev[None, :]) @ Q.T + mu * jnp.eye(nf)
    bad = ~jnp.all(jnp.isfinite(Hr)) | ~(big + mu > 0)    # zero at mu = 0: raise mu
    Hr = jnp.where(bad, jnp.eye(nf), Hr)
    z = d.first[f]
    lo, hi = data.free_lo - z, data.free_hi - z
    s = box_qp(Hr, g, jnp.minimum(lo, 0.0), jnp.maximum(hi, 0.0), warm).x
    q = mm(s, mm(H, s))
    return FreeStep(s, q), dV1 + mm(g, s), dV2 + 0.5 * q, bad


FREE_FLOOR = 1e-6
"""The smallest curvature of the free first-state components' step, relative to their
largest (:func:`_free_first_step`)."""


class FreeStep(NamedTuple):
    """The step of the free first-state components (the last entry of a pass's
    feedforward ``l`` where ``problem.free_initial``): ``step`` ``(nf,)`` and its
    curvature ``curv`` :math:`s^T V_{ff} s`, which :func:`curvature` leaves out (the
    regularization's unit is the controls')."""

    step: jnp.ndarray
    curv: jnp.ndarray


def curvature(l, dV2):
    r"""The scale of :math:`Q_{uu}` seen by the step of a backward pass: its mean curvature
    along the feedforward step, :math:`|2\, dV_2| / \sum_k |l_k|^2 = |\sum_k l_k^T Q_{uu,k}
    l_k| / \sum_k l_k^T l_k` (a Rayleigh quotient of the unregularized :math:`Q_{uu}`;
    1 where the step is 0 or not finite). Multiplying the cost by :math:`c` multiplies it by
    :math:`c`; a large :math:`\mu` shortens the step but leaves it the curvature along the
    gradient direction."""
    free = [a for a in l if isinstance(a, FreeStep)]     # not the controls' curvature
    ll = sum(jnp.sum(a * a) for a in l if not isinstance(a, FreeStep))
    dV2 = dV2 - sum((0.5 * a.curv for a in free), start=0.0)
    h = jnp.abs(2.0 * dV2) / jnp.where(ll > 0, ll, 1.0)
    return jnp.where((ll > 0) & jnp.isfinite(h) & (h > 0), h, 1.0)


def mu_unit(options, l, dV2):
    """The unit of ``mu_init``, ``mu_min`` and ``mu_max``: :func:`curvature` where
    ``options.mu_relative``, else 1 (absolute, Tassa's)."""
    return jnp.where(jnp.asarray(options.mu_relative, bool), curvature(l, dV2), 1.0)


def stationarity(dV1, dV2):
    r"""The stationarity measure of the backward pass: the largest reduction the local model
    predicts along the step direction, :math:`\max_{\alpha \ge 0} -(\alpha\, dV_1 +
    \alpha^2 dV_2) = dV_1^2 / (4\, dV_2)` (``inf`` where the model is unbounded along it).

    Without regularization and inside the box it is the expected reduction of the full step,
    half the squared Newton decrement :math:`\sum_k Q_u^T Q_{uu}^{-1} Q_u / 2`; unlike that
    reduction it does not shrink as the regularization :math:`\mu` grows (a large
    :math:`\mu` shortens the step, :math:`k \approx -Q_u/\mu`, but the model's decrease
    along it stays :math:`|Q_u|^2 / (2 h)` for a curvature :math:`h`), so a solve whose line
    search keeps failing is not taken for stationary. NaN where the pass's terms are (a
    non-finite local model), so that no test takes it for small."""
    out = jnp.where(dV2 > 0, dV1 * dV1 / (4.0 * jnp.where(dV2 > 0, dV2, 1.0)),
                    jnp.where(dV1 < 0, jnp.inf, 0.0))
    return jnp.where(jnp.isnan(dV1) | jnp.isnan(dV2), jnp.nan, out)   # never a NaN as 0


def regularized_backward(problem, data, d, state, options, gains_only=False):
    """Backward pass, increasing mu until every H is positive definite (or mu > mu_max), for
    the iLQR state ``state`` and options ``options`` of :mod:`stiffopt.ilqr`.

    Returns:
        ``(out, mu, delta, newton)``: the pass's output (:func:`backward_pass`), the mu and
        growth factor it ran at, and the stall probe's Newton decrement (below; ``inf``
        where none was probed).

    The pass is traced once, inside the loop (the first trip uses the current mu). With
    ``mu_relative`` the first iteration of a solve (``state.iteration == 0``) with
    ``mu_init > 0`` makes a first trip at mu = 0 to measure the :func:`curvature` of
    :math:`Q_{uu}`, then one at ``mu_init`` times it. With ``gains_only`` (the feedback law
    of a finished solve, Algorithm 1's output) it starts at mu = 0: the gains are those of
    the unregularized model wherever it is positive definite; where it is not, mu starts
    from ``state.mu`` (the solve's own last regularization) and grows by ``mu_factor``
    afresh, not from the unit of the failed pass (where ``state.mu`` is 0 that unit is
    still the floor, and with ``gains_mu > 0`` its first trip is the unit's measure: a
    known limit, docs/findings.md "Session 37").
    """

    def run(mu):
        return backward_pass(problem, data, d, state.us, state.l, mu,
                             (options.reg_control, options.reg_state))

    gains_only = jnp.asarray(gains_only, bool)
    rel_init = jnp.asarray(options.mu_relative, bool) & (state.iteration == 0) & (
        options.mu_init > 0) & ~gains_only
    # the final gains at gains_mu times the curvature: a second trip, as mu_init's
    gains_reg = gains_only & (options.gains_mu > 0)
    second = rel_init | gains_reg       # a first trip at mu = 0 measures the curvature

    def unit(out):
        return mu_unit(options, out[0], out[3])

    # one step before the stall test can fire, the schedule restarts from mu = 0: the
    # stationarity measure of its first positive definite pass (the Newton decrement where
    # Q_uu is positive definite) classifies a stall
    # (once per stall count: a probe whose step is rejected keeps its value)
    probe = (state.stalled >= options.stall_iter - 1) & ~jnp.isfinite(state.newton) & \
        ~rel_init & ~gains_only

    def cond(c):
        out, mu, _, trip = c
        return (trip == 0) | (second & (trip == 1)) | (
            out[4] & (mu <= options.mu_max * unit(out)))

    def body(c):
        out, mu, delta, trip = c
        grow = jnp.maximum(options.mu_factor, delta * options.mu_factor)
        init_now = second & (trip == 1)
        delta = jnp.where((trip == 0) | init_now, delta, grow)
        mu = jnp.where(trip == 0, mu, jnp.where(
            init_now, jnp.where(gains_reg, options.gains_mu, options.mu_init) * unit(out),
            jnp.maximum(options.mu_min * unit(out), mu * grow)))
        # the gains of a finished solve whose unregularized pass is not positive definite:
        # from the solve's own last regularization, growing by mu_factor afresh, never
        # floored by the unit of a failed pass (its steps at the identity made that unit
        # 3.7e13 on a new user's throwing arm, and the gains 1e-7 for 2; session 37).
        # Where the solve's mu is 0 the unit of the failed pass is still the floor.
        own = gains_only & ~gains_reg & (state.mu > 0)
        mu = jnp.where(own & (trip == 1), state.mu, jnp.where(own & (trip > 1), mu * grow, mu))
        return run(mu), mu, delta, trip + 1

    start_mu = jnp.where(rel_init | gains_only | probe, 0.0, state.mu)
    out = jax.eval_shape(run, start_mu)
    dummy = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), out)
    # the gains of a finished solve grow mu afresh from the solve's own (delta 1, body):
    # the solve's delta, grown by a streak of rejections, would jump it by its factor
    delta0 = jnp.where(gains_only, jnp.ones_like(state.delta), state.delta)
    out, mu, delta, _ = jax.lax.while_loop(cond, body, (dummy, start_mu, delta0,
                                                        jnp.asarray(0)))
    newton = jnp.where(probe, jnp.where(out[4], jnp.inf, stationarity(out[2], out[3])),
                       state.newton)
    return out, mu, delta, newton
