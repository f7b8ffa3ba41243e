r"""Algorithm 1's outer loop: inner solves at fixed timing alternating with outer updates.

The outer variables ``v`` (:mod:`~stiffopt.temporal.variables`) travel through every piece
as one vector; each piece unpacks them into a :class:`~stiffopt.ProblemData` where it needs
durations:

1. :func:`first_inner_solve` -- :func:`~stiffopt.temporal.variables.pack` the nominal
   timing and solve the controls there (Algorithm 1, lines 2-6);
2. :func:`start` -- the exact gradient (and Hessian) of :math:`J^*` there
   (:mod:`~stiffopt.temporal.sensitivities`) and the update rule's ``init``;
3. :func:`outer_step` -- the rule's ``propose`` (line 7), the inner solve at the new timing
   (lines 4-6), its gradient, and the rule's ``update`` (accept or reject).

Each piece is one compiled function (``jax.jit``; the problem, the variables and the rule
are static). The unbatched solve calls them from Python (:func:`solve_from_python`, through
:func:`stiffopt.driver.drive`); :func:`outer_loop` composes the same functions inside one
``lax.while_loop``, which :func:`~stiffopt.temporal.solve_spatiotemporal_batch` ``vmap``-s.

Inner solves (beyond the paper; :mod:`~stiffopt.temporal.inner`): each is warm-started
from the closed-loop rollout of the previous feedback law at the new durations, and solved
to the tolerance ``min(inexact_tol, INNER_ACCURACY |g . step| / |J|)``
(:func:`~stiffopt.temporal.inner.inner_options`) as soon as its cost is below the current
timing's (so the step is accepted), and otherwise until its own model says it will not get
there (the reduction it still predicts, :func:`~stiffopt.ilqr.stationarity`, below
:data:`~stiffopt.ilqr.HOPELESS` times the gap: ``ABOVE_REFERENCE``, the step is rejected)
or to the full ``tol``; the loop stops only after a step below its ``tol``, solved to full
precision. On the swing (N = 400) these cut the inner iterations from 233 to 52 for the same
optimum (benchmarks/RESULTS.md).

Not misled by its inner solves (issue 15 item 3): the outer gradient of every inner solve is
corrected for that solve's remaining control error
(:func:`~stiffopt.temporal.sensitivities.newton_corrected_gradient`; on the acrobot the
envelope gradient of a loose solve had the wrong sign), and where the step or trust radius
collapses at a timing not shown stationary the loop first re-solves it at the full inner
tolerance and restarts the update rule from the exact gradient and Hessian there
(:data:`MAX_RESTARTS`) before it says ``NO_PROGRESS``. A collapse after such a restart is
taken as evidence that the analytic derivatives are not accurate enough at the inner
solves' precision: from then on the loop measures the gradient and the diagonal Hessian of :math:`J^*` by
central differences of full inner solves (:data:`FD_STEPS`; the acrobot of the suite) and
tests the stop on them.

A time limit (``should_stop``, from Python only: the receding-horizon controller's compute
budget) is polled within the inner solves (:func:`~stiffopt.temporal.inner.polled_inner_solve`:
chunks of iterations, sized to the time left of a
:class:`~stiffopt.temporal.inner.Deadline`) and before each outer derivative evaluation and
in the final re-solve; where it fires the solve ends ``INTERRUPTED`` with the best iterate
so far (:func:`stopped_state`).

Compiled code: one inner solve (local models, backward pass, line search and, on a finished
state, the gains only) serves the first solve, every outer step and the final feedback law;
one function gives the outer gradient and, at the first solve only, the exact Hessian; the
latter compiles in a background thread while the inner solve compiles where
``STIFFOPT_PARALLEL_COMPILE=1`` (:data:`PARALLEL_COMPILE`, off by default). The swing's first
solve compiled in 14-16 s with that thread (2-core CPU; benchmarks/RESULTS.md).
"""
from __future__ import annotations

import os
import threading
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..ilqr import ILQRState, converged_to, ilqr_init
from ..solver import with_final_gains
from ..status import RUNNING, Status
from .inner import (fd_inner_options, inner_options, inner_solve, polled_inner_solve,
                    stops_before, timed_work, zero_policy)
from .options import OuterSettings
from .sensitivities import jit_outer_derivatives
from .updates import outward, stationary
from .variables import pack


class OuterState(NamedTuple):
    """State of the outer loop (all arrays).

    Attributes:
        v: ``(nv,)`` log free durations, then free parameters.
        cost: ``()`` optimal cost of the kept inner solve.
        grad: ``(nv,)`` :math:`dJ^*/dv` there.
        update: the update rule's state (e.g. the inverse Hessian and trust radius).
        inner: the kept inner :class:`~stiffopt.ilqr.ILQRState`.
        iteration: ``()`` outer iterations; inner_iterations: ``()`` their sum.
        status: ``()`` ``RUNNING`` (-1) or a :class:`~stiffopt.Status`.
        step: ``()`` last step size (inf norm).
        refine: ``()`` bool, the next outer iteration re-solves the kept timing at the full
            inner tolerance and restarts the update rule there (:data:`MAX_RESTARTS`).
        restarts: ``()`` how many such restarts were made.
        probe: ``()`` 0, or ``k`` in ``1 .. 2 nv``: the next outer iteration solves the
            ``k``-th point of the finite-difference stencil around the kept timing
            (:data:`FD_STEPS`); fd: ``(2 nv,)`` the costs found at the stencil points.
        fd_mode: ``()`` bool, the gradient and Hessian of the kept timing come from
            finite differences of :math:`J^*` (after the last restart, :data:`FD_STEPS`).
        fd_step: ``(nv,)`` the stencil's offset per variable (0: not yet adapted,
            ``FD_STEPS * tol``; :data:`FD_QUADRATIC`).
        cost0: ``()`` the cost of the first inner solve (the scale of the stationarity
            test where J* goes to zero, :data:`~stiffopt.temporal.updates.STATIONARY_FLOOR`).
        uncorrected: ``()`` how many outer gradients were the envelope gradient because
            their correction's pass failed
            (:func:`~stiffopt.temporal.sensitivities.newton_corrected_gradient`);
            grad_corrected: ``()`` bool, ``grad`` is not one of them.
    """

    v: jnp.ndarray
    cost: jnp.ndarray
    grad: jnp.ndarray
    update: tuple
    inner: ILQRState
    iteration: jnp.ndarray
    inner_iterations: jnp.ndarray
    status: jnp.ndarray
    step: jnp.ndarray
    refine: jnp.ndarray = False
    restarts: jnp.ndarray = 0
    probe: jnp.ndarray = 0
    fd: jnp.ndarray = None
    fd_mode: jnp.ndarray = False
    fd_step: jnp.ndarray = None
    cost0: jnp.ndarray = None
    uncorrected: jnp.ndarray = 0
    grad_corrected: jnp.ndarray = True


def _typed(state: OuterState) -> OuterState:
    """Fixed scalar dtypes: init and step states share one signature (no recompiles)."""
    f, i = jnp.float64, jnp.int32
    return state._replace(cost=jnp.asarray(state.cost, f),
                          iteration=jnp.asarray(state.iteration, i),
                          inner_iterations=jnp.asarray(state.inner_iterations, i),
                          status=jnp.asarray(state.status, i), step=jnp.asarray(state.step, f),
                          refine=jnp.asarray(state.refine, bool),
                          restarts=jnp.asarray(state.restarts, i),
                          probe=jnp.asarray(state.probe, i),
                          fd=jnp.asarray(state.fd, f) if state.fd is not None
                          else jnp.full((2 * state.v.shape[0],), jnp.inf, f),
                          fd_mode=jnp.asarray(state.fd_mode, bool),
                          fd_step=jnp.asarray(state.fd_step, f) if state.fd_step is not None
                          else jnp.zeros((state.v.shape[0],), f),
                          cost0=jnp.asarray(state.cost if state.cost0 is None else state.cost0,
                                            f),
                          uncorrected=jnp.asarray(state.uncorrected, i),
                          grad_corrected=jnp.asarray(state.grad_corrected, bool))


@partial(jax.jit, static_argnums=(0, 1))
def _first_inner(update, variables, data, opts, settings):
    """``(v, options)`` of :func:`first_inner_solve`, as one compiled call."""
    v = pack(variables, data)
    return v, inner_options(update, opts, jnp.full(v.shape, jnp.inf), settings, jnp.inf)


def first_inner_solve(problem, variables, update, data, us, opts, settings, should_stop=None):
    """``(v, inner)``: the nominal timing and its inner solve from the open-loop rollout of
    ``us``; it has no cost to beat, so it may stop at ``inexact_tol``. With ``should_stop``
    (:func:`polled_inner_solve`): ``(v, inner, stopped)``."""
    v, first_opts = _first_inner(update, variables, data, opts, settings)
    if should_stop is None:
        return v, inner_solve(problem, variables, v, data, us, first_opts,
                              *zero_policy(problem, us))
    return (v,) + polled_inner_solve(problem, variables, v, data, us, first_opts,
                                     *zero_policy(problem, us), should_stop)


@partial(jax.jit, static_argnums=0)
def _start_state(update, v, inner: ILQRState, g, H, ok, settings, corrected=True) -> OuterState:
    # a gradient of J* that is not finite at the start has no step to give (the loop ran to
    # its cap on NaN steps): NON_FINITE, as a non-finite first inner solve
    status = jnp.where((inner.status == int(Status.NON_FINITE)) | ~jnp.all(jnp.isfinite(g)),
                       int(Status.NON_FINITE), RUNNING)
    return _typed(OuterState(v, inner.cost, g, update.init(g, H, ok, settings), inner, 0,
                             inner.iteration, status, jnp.inf,
                             uncorrected=(~jnp.asarray(corrected)).astype(jnp.int32),
                             grad_corrected=corrected))


def start(problem, variables, update, data, v, inner, opts, settings,
          initial_hessian=None) -> OuterState:
    """The outer state after the first inner solve (gradient and, for the rule's start,
    the exact Hessian of :math:`J^*`; with ``initial_hessian``, an ``(nv, nv)`` positive
    definite matrix validated by :func:`~stiffopt.temporal.options.resolve`, the gradient
    only and that matrix: the same compiled functions, whose Hessian branch is then not
    taken)."""
    given = initial_hessian is not None
    g, H, ok, corrected = jit_outer_derivatives(problem, variables, update.exact_hessian, v,
                                                data, inner, opts, jnp.asarray(not given),
                                                corrected=True)
    if given:
        H, ok = jax.device_put((np.asarray(initial_hessian, float), np.bool_(True)))
    return _start_state(update, v, inner, g, H, ok, settings, corrected)


@partial(jax.jit, static_argnums=(0, 1))
def propose(update, variables, state: OuterState, settings):
    """Algorithm 1, line 7: the next outer variables."""
    return update.propose(state.update, variables, state.v, state.grad, settings)


MAX_RESTARTS = 2
"""Where the outer loop would stop with ``NO_PROGRESS`` (its step or trust radius collapsed at
a timing not shown stationary), it first re-solves the kept timing at the full inner
tolerance, takes the exact gradient (and, for rules with ``exact_hessian``, the exact
Hessian) there and restarts the update rule from them (a fresh trust radius), at most
``MAX_RESTARTS`` times. The collapse comes from decisions made on inaccurate information:
gradients of inexact inner solves and a quasi-Newton matrix built from them (the swing 0.38
-> 0.46 m: a BFGS curvature 7 times below the exact one, so every full step overshot and
was rejected; issue 15 item 3). The last of them also switches the loop to
finite-difference gradients (:data:`FD_STEPS`): a collapse after a restart from the exact
derivatives shows them not accurate enough; a collapse after that stops."""

FD_STEPS = 100.0
r"""At its last restart (:data:`MAX_RESTARTS`: a second collapse, after a restart from the
exact gradient and Hessian) the outer loop stops trusting the analytic derivatives: it
measures the gradient and the diagonal of the Hessian of :math:`J^*` by central differences with step ``FD_STEPS * tol`` in each outer variable (log-duration
units: 1e-3 at the default ``tol``, the resolution of the stationarity test,
:data:`~stiffopt.temporal.updates.STATIONARY_STEPS`), from ``2 nv`` inner solves at the full
tolerance warm-started from the kept one, there and after every accepted step (each a
full solve too); the update rule takes them as its gradient and quasi-Newton matrix
(:meth:`~stiffopt.temporal.updates.QuasiNewton.refresh`) and the stop is tested on them
(CONVERGED where the finite-difference Newton step and gradient are small). Why: on the
acrobot (issue 15; docs/findings.md) the inner solves end at the Gauss-Newton model's
precision (a Newton decrement of 1e-5 |J|), where :math:`J^*` is still smooth to ~1e-5 but
the Newton-corrected gradient scatters by +-1-5 around a slope of -2 (and by 1e2 at
single solves), so the BFGS matrix drifts and the steps collapse; the central differences
agree with the slope of :math:`J^*` along the loop's own accepted steps, and at the first
restart the exact Hessian was 4e5 against a measured curvature of 135. A solve that needs
at most one restart never probes (every other suite problem and the paper's experiments
need none; the hopping point mass from durations (0.218, 0.348, 0.261) one: switching
there at the first collapse took 64 outer / 113 inner iterations instead of 17 / 34 for
the same optimum; the acrobot, switched at the first collapse, 75 / 6913 instead of
93 / 10455, both before its inner solves in this mode used :data:`~stiffopt.temporal.inner.FD_REGULARIZATION`;
with it, switched at the first collapse, 71 / 3096 instead of 70 / 2624, and the hopping
point mass 64 / 113 as before: session 23)."""


FD_QUADRATIC = 1e-4
r"""The finite-difference stencil (:data:`FD_STEPS`) must stay where :math:`J^*` is close to
its parabola: where the parabola through a variable's three costs rises by more than
``FD_QUADRATIC * |J|`` over one offset (:math:`\tfrac12 |h_i| d_i^2`, ``h_i`` its
curvature), that offset shrinks to the one whose rise is ``FD_QUADRATIC * |J|`` (not below
``tol``, :func:`_fd_offsets`) and the stencil is solved again before its model is used. Why
(session 34, a new user's hopper with via costs of weight 1e5): at offsets of 1e-3 the
curvature of 7.2e4 (in log-duration units, against J 0.0136) made the stencil's costs rise
by 2.6 |J|, and the central difference's error (the third derivative's, about 4e5 * d^2 / 6)
read 0.072 at a stationary timing (0.0009 at offsets of 1e-4): the loop stopped
``NO_PROGRESS`` and reported that as the gradient. On the acrobot, the mode's first use
(curvature 135 at J 5.8), the rise at 1e-3 is 1e-5 |J| and nothing changes."""


def _fd_offsets(state, settings):
    """``(nv,)`` the stencil's offset per variable: ``state.fd_step`` where adapted, else
    ``FD_STEPS * tol``."""
    return jnp.where(state.fd_step > 0, state.fd_step, FD_STEPS * settings.tol)


def _fd_model(v, cost, fd, step, settings):
    """``(g, H, g_ok, h_ok, curvature)``: the gradient and diagonal Hessian of :math:`J^*` at
    ``v`` (cost ``cost``) from the costs ``fd`` at the stencil ``v + d_i e_i, v - d_i e_i``
    (``step``: ``(nv,)`` the offsets ``d_i``; the parabola through the three values per
    variable, offsets clipped to the box); ``g_ok`` where every offset is positive and every
    value finite, ``h_ok`` where also every curvature is positive (a negative one: a lower
    cost next to the kept one, whose solve found a higher valley; the quasi-Newton matrix is
    then kept); ``curvature``: ``(nv,)`` the parabolas' curvatures, whatever their sign.

    A variable on a bound of its box has one side only: its gradient is the one-sided
    difference, its curvature is not measured (0, and 1 in ``H``), and it counts as
    ``h_ok`` only where that gradient presses on the bound (:func:`~stiffopt.temporal.
    updates.outward`: the projected Newton step holds it there and needs no curvature of
    it). Without this a stencil at a bound was never ``g_ok``, so a free parameter resting
    on its bound ran the finite-difference mode to the outer cap (session 35)."""
    dp = jnp.clip(v + step, settings.lo, settings.hi) - v
    dm = v - jnp.clip(v - step, settings.lo, settings.hi)
    Jp, Jm = fd[0::2], fd[1::2]
    safe = lambda d: jnp.where(d > 0, d, 1.0)  # noqa: E731
    a = (Jp - cost) / safe(dp)
    b = (cost - Jm) / safe(dm)
    both = (dp > 0) & (dm > 0)
    h = jnp.where(both, 2.0 * (a - b) / safe(dp + dm), 0.0)
    g = jnp.where(both, (a * dm + b * dp) / safe(dp + dm), jnp.where(dp > 0, a, b))
    used = jnp.where(dp > 0, jnp.isfinite(Jp), True) & jnp.where(dm > 0, jnp.isfinite(Jm), True)
    g_ok = jnp.all((dp > 0) | (dm > 0)) & jnp.all(used) & jnp.isfinite(cost) & (v.shape[0] > 0)
    pressing = outward(v, g, settings)
    h_ok = g_ok & jnp.all(jnp.where(both, h > 0, pressing))
    return jnp.where(g_ok, g, 0.0), jnp.diag(jnp.where(h > 0, h, 1.0)), g_ok, h_ok, h


def _probe_point(state: OuterState, settings):
    """The stencil point of ``state.probe`` (``k`` in ``1 .. 2 nv``: variable ``(k-1)//2``,
    plus for odd ``k``, minus for even ``k``)."""
    nv = state.v.shape[0]
    k = jnp.maximum(state.probe - 1, 0)
    sign = jnp.where(k % 2 == 0, 1.0, -1.0)
    e = jnp.where(jnp.arange(nv) == k // 2, sign * _fd_offsets(state, settings), 0.0)
    return jnp.clip(state.v + e, settings.lo, settings.hi)


def _pick(c, a, b):
    """The pytree ``a`` where ``c``, else ``b`` (leaf by leaf, traced)."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)


@partial(jax.jit, static_argnums=0)
def accept(update, state: OuterState, v_new, inner: ILQRState, g_new, H, H_ok,
           settings: OuterSettings, g_corrected=True) -> OuterState:
    """Keep or reject the inner solve at ``v_new`` (the rule decides) and test the stop.

    After a refining iteration (``state.refine``: ``v_new`` is the kept timing, solved at
    the full inner tolerance) the solve is kept and the rule restarts from its gradient
    ``g_new`` and Hessian ``H`` (where ``H_ok``); a ``NO_PROGRESS`` stop asks for such an
    iteration first (:data:`MAX_RESTARTS`); after the last of them the loop measures its
    gradients by finite differences (:data:`FD_STEPS`): a probing iteration
    (``state.probe``) only records the cost at its stencil point; after the last one the
    rule takes the finite-difference model and the stop is tested on it."""
    nv = state.v.shape[0]
    # in finite-difference mode the analytic gradient enters no quasi-Newton update (y = 0)
    g_rule = jnp.where(state.fd_mode, state.grad, g_new)
    ok, rule_state, stop = update.update(state.update, state.v, state.grad, state.cost, v_new,
                                         inner.cost, g_rule, settings, state.cost0)
    probing = state.probe > 0
    refined = state.refine & jnp.isfinite(inner.cost) & (inner.cost <= state.cost)
    ok = jnp.where(state.refine, refined, ok) & ~probing
    rule_state = _pick(refined, update.init(g_new, H, H_ok, settings),
                       _pick(state.refine | probing, state.update, rule_state))
    stop = jnp.where(state.refine, jnp.where(refined, RUNNING, int(Status.NO_PROGRESS)), stop)
    # finite-difference mode: an accepted step is followed by the stencil, whose model
    # decides the stop
    fd_step = ok & state.fd_mode
    stop = jnp.where(probing | fd_step, RUNNING, stop)
    # the last restart (a collapse after a restart from the exact derivatives) switches
    fd_now = refined & (state.restarts >= MAX_RESTARTS)
    start_probes = (fd_now | fd_step) & (nv > 0)
    k = jnp.maximum(state.probe - 1, 0)
    fd = jnp.where(probing, state.fd.at[k].set(jnp.where(jnp.isfinite(inner.cost), inner.cost,
                                                         jnp.inf)), state.fd)
    last = probing & (state.probe >= 2 * nv)
    offsets = _fd_offsets(state, settings)
    g_fd, H_fd, g_ok, h_ok, curv = _fd_model(state.v, state.cost, fd, offsets, settings)
    # a stencil that left the parabola's region is solved again at smaller offsets
    allowed = FD_QUADRATIC * jnp.maximum(jnp.abs(state.cost), 1e-300)
    fits = jnp.maximum(settings.tol, jnp.sqrt(2.0 * allowed / jnp.maximum(jnp.abs(curv),
                                                                           1e-300)))
    shrink = last & g_ok & (0.5 * jnp.abs(curv) * offsets ** 2 > allowed) & (
        fits < 0.5 * offsets)
    redo = jnp.any(shrink)
    new_offsets = jnp.where(shrink, fits, offsets)
    use_fd = last & g_ok & ~redo
    rule_state = _pick(use_fd, update.refresh(rule_state, g_fd, H_fd, h_ok, settings),
                       rule_state)
    Hinv_fd = jnp.diag(1.0 / jnp.diag(H_fd))
    stop = jnp.where(use_fd & h_ok & stationary(state.v, g_fd, Hinv_fd, state.cost, settings,
                                                   state.cost0),
                     int(Status.CONVERGED), stop)
    probe = jnp.where(start_probes | redo, 1, jnp.where(probing & ~last, state.probe + 1, 0))
    s = v_new - state.v
    step = jnp.max(jnp.abs(s)) if s.shape[0] else jnp.asarray(0.0)
    keep = lambda a, b: _pick(ok, a, b)  # noqa: E731
    it = state.iteration + 1
    again = (stop == int(Status.NO_PROGRESS)) & ~state.refine & ~state.fd_mode & (
        state.restarts < MAX_RESTARTS) & (it < settings.max_outer)
    stop = jnp.where(again, RUNNING, stop)
    status = jnp.where(stop != RUNNING, stop,
                       jnp.where(it >= settings.max_outer, int(Status.MAX_ITERATIONS), RUNNING))
    grad = jnp.where(use_fd, g_fd, keep(g_new, state.grad))
    grad_corrected = use_fd | keep(jnp.asarray(g_corrected), state.grad_corrected)
    # a kept gradient that is not finite gives the next step nothing (every step after it
    # was NaN, to the cap): NON_FINITE. (A gradient left uncomputed on purpose, NaN at the
    # cap without derivatives or after a stop, ends the loop there anyway.)
    status = jnp.where((status == RUNNING) & ~jnp.all(jnp.isfinite(grad)),
                       int(Status.NON_FINITE), status)
    return _typed(OuterState(keep(v_new, state.v), keep(inner.cost, state.cost), grad,
                             rule_state, keep(inner, state.inner), it,
                             state.inner_iterations + inner.iteration, status, step, again,
                             state.restarts + again, probe,
                             jnp.where(start_probes | redo, jnp.inf, fd),
                             state.fd_mode | fd_now, jnp.where(redo, new_offsets, offsets),
                             state.cost0, state.uncorrected + (~jnp.asarray(g_corrected)),
                             grad_corrected))


def outer_step(problem, variables, update, data, state: OuterState, opts,
               settings: OuterSettings, should_stop=None, derivatives: bool = True
               ) -> OuterState:
    """One outer iteration of Algorithm 1 (line 7, then lines 4-6 at the new timing); with
    ``state.refine`` instead the kept timing re-solved at the full inner tolerance, with the
    exact Hessian there (:data:`MAX_RESTARTS`); with ``state.probe`` a point of the
    finite-difference stencil around it (:data:`FD_STEPS`). In finite-difference mode
    every inner solve runs at the full tolerance. With ``should_stop`` (from Python only)
    it is polled during the inner solve and before the outer derivatives; where it fires
    the step ends ``INTERRUPTED`` (:func:`stopped_state`). ``derivatives = False`` (from
    Python only, for the last iteration ``max_outer`` allows:
    :attr:`~stiffopt.TemporalOptions.gradient_at_cap`) skips the outer derivatives at
    the new timing: the step is kept or rejected on its cost, the kept gradient is NaN
    where it was accepted, and a stop its test could not make says ``MAX_ITERATIONS``
    (:func:`_without_derivatives`)."""
    v_new, step_opts = _next_inner(update, variables, state, opts, settings)
    inner, stopped = polled_inner_solve(problem, variables, v_new, data, state.inner.us,
                                        step_opts, state.inner.xs, state.inner.L, should_stop)
    if stopped or (should_stop is not None and stops_before(should_stop, "step")):
        return stopped_state(state, v_new, inner)
    if not derivatives:
        return _without_derivatives(update, state, v_new, inner, settings)
    g_new, H, H_ok, corrected = timed_work(should_stop, "step", lambda: jit_outer_derivatives(
        problem, variables, update.exact_hessian, v_new, data, inner, opts, state.refine,
        corrected=True))
    return accept(update, state, v_new, inner, g_new, H, H_ok, settings, corrected)


@partial(jax.jit, static_argnums=(0, 1))
def _next_inner(update, variables, state: OuterState, opts, settings):
    """``(v_new, options)``: the timing of the next outer iteration (:func:`outer_step`) and
    the options of its inner solve, as one compiled call (from Python these were some 30
    eager operations per outer step)."""
    v_new = jnp.where(state.refine, state.v,
                      jnp.where(state.probe > 0, _probe_point(state, settings),
                                propose(update, variables, state, settings)))
    step_opts = inner_options(update, opts, v_new - state.v, settings, state.cost, state.grad)
    full = step_opts._replace(early_tol=jnp.zeros_like(step_opts.early_tol),
                              mu_init=jnp.zeros_like(step_opts.mu_init))
    exact = state.refine | (state.probe > 0) | state.fd_mode
    return v_new, _pick(state.fd_mode, fd_inner_options(full),
                        _pick(exact, full, step_opts))


def _without_derivatives(update, state: OuterState, v_new, inner: ILQRState, settings):
    """:func:`accept` of the last outer iteration without its derivatives (from Python):
    the gradient at ``v_new`` NaN, no Hessian; the loop ends at its cap whatever the
    rule says (a stationarity test on a NaN gradient fails: its ``NO_PROGRESS`` is the
    cap's ``MAX_ITERATIONS``). Host arithmetic and transfers only (nothing compiles inside
    a controller's time limit)."""
    nv = state.v.shape[0]
    g, H, ok, corrected = jax.device_put((np.full(nv, np.nan), np.eye(nv), np.bool_(False),
                                          np.bool_(True)))
    out = accept(update, state, v_new, inner, g, H, ok, settings, corrected)
    if int(out.status) == int(Status.NO_PROGRESS):      # (at the cap it is never RUNNING)
        out = out._replace(status=jax.device_put(np.int32(Status.MAX_ITERATIONS)))
    return out


def outer_loop(problem, variables, update, data, us, opts, settings) -> OuterState:
    """The whole of Algorithm 1 as one traced function (for ``vmap`` over a batch)."""
    v, inner = first_inner_solve(problem, variables, update, data, us, opts, settings)
    state = start(problem, variables, update, data, v, inner, opts, settings)
    return jax.lax.while_loop(
        lambda s: s.status == RUNNING,
        lambda s: outer_step(problem, variables, update, data, s, opts, settings), state)


def stopped_state(state: OuterState, v_new, inner: ILQRState) -> OuterState:
    """The outer state of a solve stopped by its ``should_stop`` during the inner solve at
    ``v_new`` (from Python): that solve's iterate where it is finite and below the kept
    cost (the best iterate so far, its gradient not computed: NaN), else the kept state;
    status ``INTERRUPTED``, its iterations counted."""
    # host arithmetic and transfers only: an eager jnp operation (even jnp.asarray of a
    # NumPy value) compiles on its first use, inside the time limit of a warmed-up controller
    cost, kept = float(inner.cost), float(state.cost)
    if np.isfinite(cost) and cost < kept:
        state = state._replace(v=v_new, cost=inner.cost, inner=inner,
                               grad=jax.device_put(np.full(state.grad.shape, np.nan)))
    return state._replace(status=jax.device_put(np.int32(Status.INTERRUPTED)),
                          inner_iterations=jax.device_put(np.int32(
                              int(state.inner_iterations) + int(inner.iteration))))


def final_solve(problem, variables, data, state: OuterState, opts, resolve: bool = True,
                should_stop=None):
    """``(inner, extra_iterations, stopped)``: the inner state of the result, with the
    feedback gains at its own trajectory, the iterations this took beyond the outer loop's,
    and whether ``should_stop`` (polled during the re-solve, :func:`polled_inner_solve`)
    ended that re-solve: then its iterate so far, with the gains at its trajectory.

    Where the kept inner solve met the full iLQR tolerance
    (:func:`~stiffopt.ilqr.converged_to`), only its gains are computed: the compiled inner
    solve with ``max_iter = 0`` and ``final_gains``. Otherwise (it stopped at a looser
    tolerance, e.g. when the outer loop ended by a trust-radius collapse or its iteration cap
    after rejected steps) it is solved again at the kept timing to the full tolerance,
    warm-started from its own feedback law: the result never comes from a loose inner solve
    (``resolve = False``, after Ctrl-C, skips that solve); like the outer loop's warm-started
    solves it starts undamped (``mu_init = 0``). The same compiled inner solve serves both
    (no code of its own)."""
    inner = state.inner
    if int(inner.status) == int(Status.NON_FINITE):
        return inner, 0, False
    gains_only = opts._replace(max_iter=jnp.zeros_like(opts.max_iter),
                               final_gains=jnp.asarray(True))
    # the gains' pass starts from the finished solve's own mu (its rollout state would
    # start from mu_init: regularized_backward's fallback where mu = 0 is not positive
    # definite reads the unit of that failed pass)
    gains_at = lambda s: inner_solve(  # noqa: E731
        problem, variables, state.v, data, s.us,
        gains_only._replace(mu_init=jnp.asarray(s.mu, jnp.asarray(gains_only.mu_init).dtype)),
        *zero_policy(problem, s.us))
    if not resolve or bool(converged_to(inner, opts.tol)):
        return with_final_gains(inner, int(inner.status), gains_at), 0, False
    full = opts._replace(final_gains=jnp.asarray(True), mu_init=jnp.zeros_like(opts.mu_init))
    if should_stop is None:
        again = inner_solve(problem, variables, state.v, data, inner.us, full, inner.xs,
                            inner.L)
        return again, int(again.iteration), False
    # polled: without the gains step (a stop may come first), then the gains at the end
    again, stopped = polled_inner_solve(problem, variables, state.v, data, inner.us,
                                        full._replace(final_gains=jnp.asarray(False)),
                                        inner.xs, inner.L, should_stop)
    if int(again.status) == int(Status.NON_FINITE):
        return again, int(again.iteration), stopped
    return with_final_gains(again, int(again.status), gains_at), \
        int(again.iteration), stopped


jit_pack = jax.jit(pack, static_argnums=0)

# ----------------------------------------------------------- run from Python
PARALLEL_COMPILE = os.environ.get("STIFFOPT_PARALLEL_COMPILE", "0") == "1"
"""Compile the outer derivatives in a thread beside the first inner solve (two compilations
at once; opt in with ``STIFFOPT_PARALLEL_COMPILE=1``). Off by default since 2026-12-15: the
test process aborted with this thread and the main thread both inside XLA's
``backend_compile_and_load`` (fresh clone, persistent cache off), and crashed twice with the
thread lowering while the main thread read the persistent cache (compiling from several
Python threads is not supported by JAX, jax-ml/jax#32354). A crash is worse than a slower
first call."""
_STARTED: set = set()


def _compile_derivatives_in_background(problem, variables, update, data, us, opts):
    """Start compiling the outer derivatives in a thread, to overlap the inner solve's
    compilation (XLA compiles without holding the GIL). Returns the thread, or ``None`` when
    this structure was compiled before in this process. A failure here only means the
    function compiles at its first call instead."""
    key = (problem, variables, update, tuple(u.shape for u in us))
    if not PARALLEL_COMPILE or key in _STARTED:
        return None
    _STARTED.add(key)
    v = jit_pack(variables, data)
    inner_shape = jax.eval_shape(lambda d, u, o: ilqr_init(problem, d, u, o), data, us, opts)

    def work():
        try:
            jit_outer_derivatives.lower(problem, variables, update.exact_hessian, v, data,
                                        inner_shape, opts, jnp.asarray(True),
                                        corrected=True).compile()
        except Exception:  # noqa: BLE001 - the foreground call compiles it then
            pass

    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    return thread


def solve_from_python(problem, variables, update, data, us, opts, settings, callbacks=(),
                      summary=lambda s: {}, should_stop=None, gradient_at_cap: bool = True,
                      initial_hessian=None):
    """Algorithm 1 run by :func:`stiffopt.driver.drive` over the compiled pieces.

    ``should_stop``: a callable of no arguments polled every :data:`~stiffopt.temporal.inner.INTERRUPT_CHUNK` inner
    iterations and before each outer derivative evaluation (a compute deadline); where it
    returns true the solve ends ``INTERRUPTED`` with the best iterate so far
    (:func:`stopped_state`; after the first inner solve: that solve's iterate, gradient
    NaN). ``gradient_at_cap = False``: the last iteration ``max_outer`` allows skips its
    outer derivatives (:func:`outer_step` with ``derivatives = False``).
    ``initial_hessian``: the quasi-Newton matrix's start instead of the exact Hessian
    (:func:`start`).

    Returns:
        ``(state, status)``: the final :class:`OuterState` and its status (``INTERRUPTED``
        on Ctrl-C, with the best state so far).
    """
    from ..driver import drive

    def init(us):
        compiling = _compile_derivatives_in_background(problem, variables, update, data, us,
                                                       opts)
        if should_stop is None:
            v, inner = first_inner_solve(problem, variables, update, data, us, opts, settings)
        else:
            v, inner, stopped = first_inner_solve(problem, variables, update, data, us, opts,
                                                  settings, should_stop)
            if stopped or stops_before(should_stop, "start"):
                if compiling is not None:
                    compiling.join()
                nv = v.shape[0]     # no gradient (NaN); transfers only: nothing compiles
                g, H, ok, corrected = jax.device_put(
                    (np.full(nv, np.nan), np.eye(nv), np.bool_(False), np.bool_(True)))
                return _start_state(update, v, inner, g, H, ok, settings, corrected)._replace(
                    status=jax.device_put(np.int32(Status.INTERRUPTED)))
        if compiling is not None:
            compiling.join()
        return timed_work(should_stop, "start", lambda: start(
            problem, variables, update, data, v, inner, opts, settings, initial_hessian))

    cap = int(settings.max_outer)

    def step(state):
        last = not gradient_at_cap and int(state.iteration) + 1 >= cap
        return outer_step(problem, variables, update, data, state, opts, settings,
                          should_stop, derivatives=not last)

    return drive(init, step, us, callbacks, summary)[:2]
