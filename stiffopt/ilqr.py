r"""iLQR for time-based switching dynamics with state jumps (paper Sect. 3.1, eqs. 12-27).

One iteration, around the nominal :math:`(\bar x, \bar u)`:

1. :func:`linearize`: :math:`A_k, B_k` of the discrete step (eq. 14, by ``jax.jacfwd``)
   and :math:`\Gamma_{k_j}` of each reset (eq. 15).
2. :func:`quadratize`: the local quadratic model of the composite cost (eq. 16).
3. :func:`~stiffopt.riccati.backward_pass`: the Riccati recursion (eqs. 20-24) with the
   jump update (eqs. 25-26) at each switch. The minimization over :math:`\delta u_k` is the
   box-constrained QP of control-limited DDP (Tassa et al. 2014), so that the new controls
   respect :math:`u_{min} \le u \le u_{max}`; feedback gains of clamped controls are 0.
   :math:`H = Q_{uu}` is regularized as :math:`H + \mu I` with Tassa et al.'s (2012)
   adaptive schedule, made scale-free (beyond the paper): its onset ``mu_init``, floor
   ``mu_min`` and ceiling ``mu_max`` are measured in units of the :func:`curvature` of
   :math:`Q_{uu}` along the step, so that multiplying the cost by any constant leaves every
   iterate unchanged (absolute values, as the paper's ``mu_min = 1e-3``, suit one cost
   scale only: costs from 1e-2 to 1e5 must work untuned). As in Levenberg-Marquardt, an
   accepted step shorter than ``reg_alpha`` raises :math:`\mu` like a rejection: with
   :math:`\mu` decreasing after every accepted step (Tassa's rule) it reached 0 and the
   Newton steps then held only at lengths of 1e-3, for hundreds of iterations (the swing;
   on trajax's cart-pole, whose cost has jumps, the damping stops earlier and higher:
   docs/findings.md; benchmarks/regularization.py).
4. :func:`~stiffopt.phases.forward_pass`: the closed-loop rollout
   :math:`u_k = \bar u_k + \alpha l_k + L_k (x_k - \bar x_k)` (clipped to the box), with a
   backtracking line search on the true cost, accepted when the actual reduction is at
   least ``c1`` times the expected one. The step sizes are tried in rounds of
   ``LINE_SEARCH_WIDTH`` rollouts run together (``vmap``); the largest accepted one is
   taken, the same step as one-at-a-time backtracking.

From a state guess (``x_init``, :mod:`stiffopt.shooting`) the state also carries the gaps
of multiple shooting: the backward pass accounts for them, the forward pass closes the
fraction ``alpha`` of each, and the line search uses FDDP's expected improvement and
acceptance while they are open (Mastalli et al. 2020); no convergence with gaps open.

The small matrices of one node (products, the factorization of :math:`Q_{uu}`) are written
with :mod:`stiffopt.linalg`, which XLA fuses into a few loops instead of a library call per
product; the box QP runs only at nodes where the unconstrained step leaves the box.

Termination (beyond the paper; :mod:`stiffopt.status` names the test that fired):

* ``CONVERGED`` -- first-order stationarity: the reduction the local model predicts along
  the step (:func:`stationarity`; without regularization the expected reduction of the full
  step, half the squared Newton decrement :math:`\sum_k Q_u^T Q_{uu}^{-1} Q_u`, of the
  box-constrained step where controls are clamped: Crocoddyl's stopping criterion) is below
  ``tol * |J|``.
  Relative to ``|J|`` it is scale-free: multiplying the cost by any constant leaves the
  iterates and the test unchanged. A small change of the cost alone is not taken for
  stationarity (a tiny step also changes it little).
* ``STALLED`` -- stagnation: ``stall_iter`` accepted steps in a row each lowered the cost
  by less than ``stall_tol * |J|`` (tiny steps or a flat descent), without the
  stationarity test firing. One step before the count can reach ``stall_iter`` the
  regularization schedule restarts from :math:`\mu = 0` once, and the stationarity
  measure of its first positive definite pass (the Newton decrement) classifies the stall:
  below ``stall_stationary * |J|`` the point is stationary to the precision of the local
  model (iLQR's Gauss-Newton model over-predicts what its steps realize near the optimum
  of the swing: each step gained < 1e-8 |J| while the regularized measure stayed at
  1e-7-6e-6 |J|; the Newton decrement there is ~1e-6 |J|) and the status is
  ``CONVERGED``, with ``state.expected`` that decrement (:func:`converged_to` tells the
  two tests apart); above it ``STALLED``. On a cost with a discontinuity (e.g. an angle
  wrapped into :math:`[0, 2\pi)`) the Newton model extends across the jump and predicts a
  large reduction (0.1-0.7 |J| on trajax's cart-pole) that only ever smaller steps realize:
  the point is stationary only from one side of the jump, ``STALLED``. The undamped probe
  step also lets such a solve leave the jump where the damped steps had crept (trajax's
  cart-pole: J 46835 at iteration 20, 244 at the 200-iteration cap).
* ``COST_JUMP`` -- a failed line search (no step accepted at the largest regularization)
  where some round of trial steps raised the cost by as much at its shortest step as at its
  longest, 8x longer (:func:`cost_jump`): the increase does not vanish with the step, a jump
  of the cost (trajax's cart-pole after 323 iterations: one node on the wrap); otherwise
  ``LINE_SEARCH_FAILED``.
* ``LINE_SEARCH_FAILED``, ``MAX_ITERATIONS``, ``NON_FINITE`` as before. The output is Algorithm 1's feedback law
:math:`u(x, t) = u_{opt}(t) + L_{opt}(t)(x(t) - x_{opt}(t))`, with gains recomputed at the
final trajectory.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from .status import MESSAGES, RUNNING, Status  # noqa: F401 (re-exported)
from .hybrid import HybridProblem, ProblemData, rollout
from .phases import (Derivatives, accepts_with_gaps, derivatives,  # noqa: F401 (re-exported)
                     expected_reduction, finite_cost, forward_pass, gaps_closed, linearize,
                     quadratize, trajectory_cost)
from .riccati import (UNROLL, FreeStep, mu_unit, backward_pass, curvature,  # noqa: F401 (re-exported)
                      regularized_backward, stationarity)


class ILQROptions(NamedTuple):
    r"""Numbers of the iLQR iteration (passed traced: changing them never recompiles).

    Attributes:
        max_iter: maximum number of iterations.
        tol: relative tolerance of the stationarity test (the reduction the local model
            predicts along the step, :func:`stationarity`, below ``tol * |J|``).
        mu_init: initial regularization of :math:`Q_{uu}` (with ``mu_relative``, like
            ``mu_min`` and ``mu_max``, in units of the :func:`curvature` of :math:`Q_{uu}`
            along the step, measured by the first backward pass of a solve).
        mu_min: below this the regularization is set to 0; the value it jumps to from 0.
        mu_max: above this the solve stops with ``LINE_SEARCH_FAILED`` (``COST_JUMP`` where
            the last line search saw a jump of the cost).
        mu_factor: Tassa's :math:`\\Delta_0` (growth factor of the regularization).
        c1: sufficient-decrease ratio of actual to expected reduction.
        min_alpha: smallest line-search step (steps are 1, 1/2, 1/4, ... down to it, and
            at most 16 of them: below 2^-15 = 3.05e-5 it acts as 2^-15).
        reg_control: weight of the control-space regularization :math:`\mu I`.
        reg_state: weight of the state-space regularization :math:`\mu B^T B`,
            :math:`\mu B^T A` (Tassa et al. 2012), which also damps the feedback gains.
        early_tol: a looser tolerance (0: off) on the stationarity measure
            (:func:`stationarity`, relative to the cost) that ends the solve as soon as the
            cost is also below ``early_below`` (a small decrease of the cost alone is not
            taken for it: a short step also changes it little); the outer loop
            of Algorithm 1 uses it to stop an inner solve early once it beats the current
            timing's cost (see :mod:`stiffopt.temporal`).
        early_below: the cost threshold of ``early_tol``; above it (with ``early_tol`` set)
            the solve stops as ``ABOVE_REFERENCE`` once its stationarity measure is below
            :data:`HOPELESS` times the gap: the outer step that asked for it is rejected
            on the inner solve's own measure of what it can still gain.
        final_gains: end the solve with one more local model and backward pass at the final
            trajectory, so that ``state.L`` is the feedback law there (Algorithm 1's
            output). The outer loop's inner solves skip it; with ``max_iter = 0`` (internal
            use) the solve only evaluates the gains at its initial trajectory.
        stall_tol: a step that lowers the cost by less than ``stall_tol * |J|`` makes no
            progress; ``stall_iter`` of them in a row end the solve with ``STALLED``.
        stall_iter: see ``stall_tol``.
        stall_stationary: a stall is ``CONVERGED`` where the unregularized Newton decrement
            (:func:`stationarity` of a backward pass at :math:`\mu = 0`, run one step
            before the stall test can fire) is below ``stall_stationary * |J|``: the point
            is stationary to the precision of the local model, whose remaining predicted
            reduction no step realizes; above it (e.g. at a jump of the cost) ``STALLED``.
        mu_relative: measure ``mu_init``, ``mu_min`` and ``mu_max`` in units of
            :math:`Q_{uu}`'s curvature (scale-free, default); ``False``: absolute numbers
            (Tassa's schedule as published).
        reg_alpha: an accepted step with line-search step below it raises the
            regularization as a rejected one does (0: never; Tassa's schedule).
        gains_mu: the regularization of the final gains (``final_gains``; with
            ``mu_relative`` in units of :math:`Q_{uu}`'s curvature along the last step;
            0: the unregularized model's gains, the default; where that model is not
            positive definite, those at the solve's own last mu, grown until it is:
            :func:`~stiffopt.riccati.regularized_backward`). Where a step's :math:`Q_{uu}`
            is far below that scale (a bang-bang plan's few unclamped steps) the
            unregularized gains are huge.

    The defaults (``mu_init = 0``, relative ``mu_min = 1e-3``, ``reg_alpha = 0.3``) were
    chosen on the whole benchmark suite (``benchmarks/regularization.py``; the table is in
    docs/findings.md). An undamped start keeps the one-step solve of LQ problems and an
    exact first inner solve of Algorithm 1, whose exact Hessian of :math:`J^*` starts the
    outer quasi-Newton matrix (with ``mu_init = 1e-2`` the hopping point mass's outer loop
    ran to its cap at the optimum).
    """

    max_iter: int = 200
    tol: float = 1e-8
    mu_init: float = 0.0
    mu_min: float = 1e-3
    mu_max: float = 1e10
    mu_factor: float = 1.6
    c1: float = 1e-4
    min_alpha: float = 1e-4
    reg_control: float = 1.0
    reg_state: float = 0.0
    early_tol: float = 0.0
    early_below: float = 0.0
    final_gains: bool = True
    stall_tol: float = 1e-7
    stall_iter: int = 10
    stall_stationary: float = 1e-4
    mu_relative: bool = True
    reg_alpha: float = 0.3
    gains_mu: float = 0.0


_ALPHAS = 0.5 ** jnp.arange(16)
LINE_SEARCH_WIDTH = 4
"""Step sizes tried together per line-search round (must divide 16). On CPU the rollout of a
small robot costs its kernel launches, not its arithmetic: 4 rollouts at once take 1.5x one."""
SCALE_FLOOR = 1e-12
"""The smallest ``|J|`` the relative tests of :func:`ilqr_step` scale by (a cost driven to 0
has no scale of its own; its tests then are absolute at this level)."""

HOPELESS = 0.1
"""With ``early_tol`` set, an inner solve whose cost is above ``early_below`` stops
(``ABOVE_REFERENCE``) once its stationarity measure is below ``HOPELESS`` times the gap to
``early_below``: its own model says it will not close the gap (issue 15 item 3)."""


class ILQRState(NamedTuple):
    """Iteration state (all arrays; per-phase tuples for trajectories).

    Attributes:
        xs: per phase ``(N_j+1, n)``; us: per phase ``(N_j, m)``; l: per phase ``(N_j, m)``
        feedforward of the last backward pass (with ``problem.free_initial`` followed by
        the step of those components of the first state); L: per phase ``(N_j, m, n)`` gains;
        cost: ``()``; mu, delta: regularization and its factor; iteration: ``()`` int;
        status: ``()`` int (``RUNNING`` = -1 while iterating); expected: the measure the
        last step's tests read: the stationarity measure of its pass
        (:func:`~stiffopt.riccati.stationarity`) where it converged, stopped above its
        reference or ran no line search; the probed Newton decrement where it converged at
        the model's precision (``stall_stationary``); otherwise the expected reduction of
        its step; alpha: last accepted step (0: none); dcost: last cost reduction;
        stalled: ``()`` int, accepted steps in a row without progress (``stall_tol``);
        gaps: per phase ``(N_j+1, n)`` multiple-shooting gaps (:mod:`stiffopt.shooting`),
        ``None`` for a single-shooting solve (then no gap term is traced at all);
        newton: ``()`` the Newton decrement probed at the current stall count (``inf``:
        not probed; ``stall_stationary``).
    """

    xs: tuple
    us: tuple
    l: tuple
    L: tuple
    cost: jnp.ndarray
    mu: jnp.ndarray
    delta: jnp.ndarray
    iteration: jnp.ndarray
    status: jnp.ndarray
    expected: jnp.ndarray
    alpha: jnp.ndarray
    dcost: jnp.ndarray
    stalled: jnp.ndarray = 0
    gaps: Optional[tuple] = None
    newton: jnp.ndarray = float("inf")


def _typed(state: ILQRState) -> ILQRState:
    """Fix the scalar fields' dtypes, so that init and step states share one signature
    (otherwise a weakly typed scalar would make the second iteration recompile)."""
    f, i = jnp.float64, jnp.int32
    return state._replace(cost=jnp.asarray(state.cost, f), mu=jnp.asarray(state.mu, f),
                          delta=jnp.asarray(state.delta, f), iteration=jnp.asarray(state.iteration, i),
                          status=jnp.asarray(state.status, i), expected=jnp.asarray(state.expected, f),
                          alpha=jnp.asarray(state.alpha, f), dcost=jnp.asarray(state.dcost, f),
                          stalled=jnp.asarray(state.stalled, i),
                          newton=jnp.asarray(state.newton, f))


# ------------------------------------------------------------------------ iteration
def _zeros_like_policy(problem, us):
    n = problem.state_dim
    l = tuple(jnp.zeros_like(u) for u in us)
    if problem.free_initial:    # the step of the free first-state components comes last
        l = l + (FreeStep(jnp.zeros(len(problem.free_initial)), jnp.asarray(0.0)),)
    L = tuple(jnp.zeros(u.shape + (n,)) for u in us)
    return l, L


def ilqr_init(problem: HybridProblem, data: ProblemData, us, options: ILQROptions) -> ILQRState:
    """Initial state: open-loop rollout of ``us`` (clipped to the bounds)."""
    us = tuple(jnp.clip(u, data.u_min, data.u_max) for u in us)
    xs = rollout(problem, data, us)
    return init_from_rollout(problem, xs, us, finite_cost(problem, data, xs, us), options)


def init_from_rollout(problem: HybridProblem, xs, us, cost, options: ILQROptions) -> ILQRState:
    """Initial state from a rollout already made (e.g. by :func:`forward_pass`, whose cost is
    ``inf`` where the rollout is not finite)."""
    l, L = _zeros_like_policy(problem, us)
    status = jnp.where(jnp.isfinite(cost),
                       jnp.where(options.max_iter > 0, RUNNING, int(Status.MAX_ITERATIONS)),
                       int(Status.NON_FINITE))
    f = jnp.asarray
    return _typed(ILQRState(xs, us, l, L, cost, f(options.mu_init), f(1.0), f(0), f(status),
                            f(0.0), f(0.0), f(0.0), f(0)))


def ilqr_step(problem: HybridProblem, data: ProblemData, state: ILQRState,
              options: ILQROptions) -> ILQRState:
    """One iLQR iteration (Algorithm 1, lines 5): local models, backward pass, line search.

    On a state whose status is already final the step only recomputes the gains ``l, L`` at
    its trajectory (the end of a solve, :data:`ILQROptions.final_gains`), and ``mu`` becomes
    the regularization they were computed at: the local models and the backward pass are
    the iteration's own, so the gains cost no extra compiled code.
    Where some :math:`Q_{uu}` stays indefinite up to ``mu_max`` (replaced by the identity)
    that pass sets the status to ``INDEFINITE_GAINS``.
    """
    d = derivatives(problem, data, state.xs, state.us)
    if state.gaps is not None:
        d = d._replace(gaps=state.gaps)
    out, mu, delta, newton = regularized_backward(problem, data, d, state, options,
                                                   gains_only=state.status != RUNNING)
    l, L, dV1, dV2, failed = out[:5]
    return jax.lax.cond(
        state.status == RUNNING,
        lambda: _line_search_update(problem, data, state, options, l, L, dV1, dV2, failed, mu,
                                    delta, newton, out[5] if state.gaps is not None else None),
        lambda: _typed(state._replace(
            # mu: the regularization the gains were computed at (Solution.info["gains_mu"])
            l=l, L=L, alpha=jnp.asarray(0.0), mu=mu,
            # gains from a Q_uu replaced by the identity are flagged, never returned silently
            status=jnp.where(failed & (state.status != int(Status.NON_FINITE)),
                             int(Status.INDEFINITE_GAINS), state.status))))


def _line_search_update(problem, data, state, options, l, L, dV1, dV2, failed, mu, delta,
                        newton, gap_terms=None):
    """Line search on the new policy, regularization schedule and convergence test; with
    gaps (``gap_terms`` of the backward pass) FDDP's expected reduction and acceptance while
    they are open, and no convergence before they are closed (:mod:`stiffopt.shooting`)."""
    decrement = stationarity(dV1, dV2)
    scale = jnp.maximum(jnp.abs(state.cost), SCALE_FLOOR)
    small_expected = (~failed) & (decrement <= options.tol * scale)

    # Backtracking over alpha = 1, 1/2, 1/4, ... in rounds of LINE_SEARCH_WIDTH step sizes
    # whose rollouts run together (vmap); the largest accepted alpha of a round is taken,
    # which is the step sequential backtracking would take.
    W = LINE_SEARCH_WIDTH

    def ls_cond(c):
        r, accepted = c[0], c[1]
        return (~accepted) & (r * W < _ALPHAS.shape[0]) & \
            (_ALPHAS[jnp.minimum(r * W, _ALPHAS.shape[0] - 1)] >= options.min_alpha)

    shooting = gap_terms is not None
    feasible = gaps_closed(state.gaps, state.xs) if shooting else True

    def ls_body(c):
        r = c[0]
        a = jax.lax.dynamic_slice(_ALPHAS, (r * W,), (W,))
        trial = jax.vmap(lambda al: forward_pass(problem, data, state.xs, state.us, l, L, al,
                                                 state.gaps))(a)
        xn, un, cn = trial[:3]
        expected = -(a * dV1 + a * a * dV2)
        ok = jnp.isfinite(cn) & (state.cost - cn > options.c1 * jnp.maximum(expected, 0.0)) \
            & (cn < state.cost) & (a >= options.min_alpha)
        if shooting:        # FDDP while gaps are open (they may cost)
            expected = jax.vmap(lambda al, x: expected_reduction(
                al, dV1, dV2, gap_terms, state.gaps, x, state.xs))(a, xn)
            ok = jnp.where(feasible, ok, jnp.isfinite(cn) & (a >= options.min_alpha)
                           & accepts_with_gaps(expected, state.cost - cn, options.c1))
        i = jnp.argmax(ok)
        pick = lambda t: jax.tree_util.tree_map(lambda z: z[i], t)  # noqa: E731
        # a round whose shortest trial raises the cost as much as its longest: a jump
        jump = c[7] | cost_jump(state.cost, cn[W - 1], cn[0], scale)
        return (r + 1, jnp.any(ok), pick(xn), pick(un), cn[i], a[i], expected[i], jump) + \
            tuple(pick(t) for t in trial[3:])

    init = (jnp.asarray(0), jnp.asarray(False), state.xs, state.us, state.cost,
            jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(False)) + \
        ((state.gaps,) if shooting else ())
    # the step is taken also where the test fires (its direction is already computed): the
    # result is then one Newton step more accurate than the point that passed the test
    run_ls = ~failed
    _, accepted, xs, us, cost, alpha, expected, jump_seen, *gaps = jax.lax.cond(
        run_ls, lambda c: jax.lax.while_loop(ls_cond, ls_body, c), lambda c: c, init)
    accepted = accepted & run_ls

    # Tassa et al. (2012) regularization schedule, its floor and ceiling in units of Q_uu's
    # curvature (mu_relative); an accepted step shorter than reg_alpha raises mu as a
    # rejection does (Levenberg-Marquardt: the model is trusted less where only a short step
    # of it held).
    unit = mu_unit(options, l, dV2)
    dec = jnp.minimum(1.0 / options.mu_factor, delta / options.mu_factor)
    mu_dec = jnp.where(mu * dec > options.mu_min * unit, mu * dec, 0.0)
    inc = jnp.maximum(options.mu_factor, delta * options.mu_factor)
    mu_inc = jnp.maximum(options.mu_min * unit, mu * inc)
    good = (accepted & (alpha >= options.reg_alpha)) | small_expected
    new_mu = jnp.where(good, mu_dec, mu_inc)
    new_delta = jnp.where(good, dec, inc)

    dcost = jnp.where(accepted, state.cost - cost, 0.0)
    it = state.iteration + 1
    new_cost = jnp.where(accepted, cost, state.cost)
    # the looser test of the outer loop's inner solves (early_tol, a schedule of its own)
    early = (options.early_tol > 0) & (new_cost < options.early_below) & (~failed) & (
        decrement <= options.early_tol * scale)
    # stagnation: accepted steps without progress in a row (rejections neither count nor reset)
    stalled = jnp.where(accepted, jnp.where((dcost <= options.stall_tol * scale) & feasible,
                                            state.stalled + 1, 0), state.stalled)
    # a stall where the unregularized Newton model (probed at mu = 0 one step before) predicts
    # less than stall_stationary |J|: stationary to the precision of the local model
    at_precision = (stalled >= options.stall_iter) & (newton <= options.stall_stationary * scale)
    # kept while the stall count stands, forgotten when it moves
    newton_kept = jnp.where(stalled == state.stalled, newton, jnp.inf)
    converged = (small_expected | early | at_precision) & feasible     # never with gaps open
    # an inner solve of the outer loop that will not get below early_below: the reduction
    # its model still predicts is small against the gap (its outer step is rejected
    # without solving it to the full tolerance)
    hopeless = (options.early_tol > 0) & jnp.isfinite(options.early_below) & (~failed) & (
        new_cost > options.early_below) & (
        decrement <= HOPELESS * (new_cost - options.early_below)) & feasible
    # a local model that is not finite (a NaN gradient: dV1, dV2 NaN) ends the solve: no
    # test may read it as small, and no step along it means anything
    model_nan = ~(jnp.isfinite(dV1) & jnp.isfinite(dV2))
    status = jnp.where(model_nan, int(Status.NON_FINITE),
             jnp.where(converged, int(Status.CONVERGED),
             jnp.where((~accepted) & (new_mu > options.mu_max * unit),
                       # a round of the line search saw a jump of the cost (cost_jump)
                       jnp.where(jump_seen, int(Status.COST_JUMP), int(Status.LINE_SEARCH_FAILED)),
             jnp.where(hopeless, int(Status.ABOVE_REFERENCE),
             jnp.where(stalled >= options.stall_iter, int(Status.STALLED),
             jnp.where(it >= options.max_iter, int(Status.MAX_ITERATIONS), RUNNING))))))
    keep = lambda new, old: jax.tree_util.tree_map(  # noqa: E731
        lambda a, b: jnp.where(accepted, a, b), new, old)
    return _typed(ILQRState(keep(xs, state.xs), keep(us, state.us), l, L,
                            jnp.where(accepted, cost, state.cost), new_mu, new_delta, it,
                            jnp.asarray(status),
                            jnp.where(at_precision & ~(small_expected | early) & feasible,
                                      newton, jnp.where(converged | hopeless | ~run_ls,
                                                        decrement, expected)),
                            jnp.where(accepted, alpha, 0.0), dcost, stalled,
                            keep(gaps[0], state.gaps) if shooting else None, newton_kept))


JUMP_FLOOR = 1e-6
"""A rejected trial step raises the cost by a jump only if by more than ``JUMP_FLOOR * |J|``
(far above rounding: a smooth cost's failed line search at its precision limit changes J by
~1e-13 |J|)."""


def cost_jump(cost, short, long, scale):
    r"""Whether two rejected trials along one direction show a jump of the cost: ``short``
    (the cost at step :math:`\alpha`) and ``long`` (at :math:`8 \alpha`, the first and last
    step of one line-search round) both exceed ``cost`` by more than :data:`JUMP_FLOOR`
    ``* scale``, the shorter step's increase at least half the longer one's. A continuous
    cost (smooth, or with a kink) changes by :math:`O(\alpha)` along a direction, 8x less
    for the 8x shorter step (less still along a descent direction, whose increase comes from
    the :math:`\alpha^2` term); a jump (an angle wrapped into :math:`[0, 2\pi)` whose node
    sits on the wrap) by the same amount however short the step. ``LINE_SEARCH_FAILED``
    becomes ``COST_JUMP`` where some round of the last line search showed one."""
    up_short, up_long = short - cost, long - cost
    return jnp.isfinite(short) & jnp.isfinite(long) & (up_short > JUMP_FLOOR * scale) & (
        up_long > JUMP_FLOOR * scale) & (up_short >= 0.5 * up_long)


def converged_to(state: ILQRState, tol):
    """Whether a finished state met the stationarity test of :func:`ilqr_step` at ``tol``
    (not only a looser ``early_tol``): the stationarity measure of its last iteration (kept
    in ``state.expected``) was below ``tol`` times the cost before that iteration's step."""
    scale = jnp.maximum(jnp.abs(state.cost + state.dcost), SCALE_FLOOR)
    return (state.status == int(Status.CONVERGED)) & (state.expected <= tol * scale)


def ilqr_loop(problem: HybridProblem, data: ProblemData, state: ILQRState,
              options: ILQROptions) -> ILQRState:
    """Iterate :func:`ilqr_step` inside ``lax.while_loop`` until the status is final, then
    (with ``options.final_gains``) once more for the gains at the final trajectory."""
    want = jnp.asarray(options.final_gains, bool)
    final = lambda s: s.status != RUNNING  # noqa: E731
    done = (state.status == int(Status.NON_FINITE)) | (final(state) & ~want)

    def body(c):
        s, _ = c
        s2 = ilqr_step(problem, data, s, options)
        # the gains always come from a gains-only pass (at gains_mu): a last step that moved
        # nothing computed gains at the trajectory, but at that iteration's regularization
        return s2, final(s) | (final(s2) & ~want)

    return jax.lax.while_loop(lambda c: ~c[1], body, (state, done))[0]


jit_init = jax.jit(ilqr_init, static_argnums=0)
jit_step = jax.jit(ilqr_step, static_argnums=0)


@partial(jax.jit, static_argnums=0)
def jit_cost_breakdown(problem, data, xs, us):
    return trajectory_cost(problem, data, xs, us)
