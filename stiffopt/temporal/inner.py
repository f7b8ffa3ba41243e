r"""The inner solves of Algorithm 1's outer loop (lines 4-6) and their time limit.

:func:`inner_solve` is iLQR at a timing ``v`` of the outer variables, warm-started from the
closed-loop rollout of the previous feedback law; :func:`inner_options` sets how precisely
an outer step's solve must end (issue 15 item 3: the outer loop is not misled by loose
solves); :func:`fd_inner_options` are the inner options of the finite-difference mode of
:mod:`~stiffopt.temporal.loop`. :func:`polled_inner_solve` runs an inner solve from Python
in chunks, polling a time limit between them (:class:`Deadline`: the receding-horizon
controller's compute budget, :mod:`stiffopt.mpc`). The outer loop itself, which composes
these, is :mod:`~stiffopt.temporal.loop`.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..ilqr import ILQROptions, ILQRState, forward_pass, ilqr_loop, init_from_rollout
from ..status import RUNNING, Status
from .options import OuterSettings
from .variables import OuterVariables, unpack


def zero_policy(problem, us):
    """``(xs, L)`` for which :func:`inner_solve` starts from the open-loop rollout of ``us``."""
    n = problem.state_dim
    return jax.device_put((tuple(np.zeros((u.shape[0] + 1, n)) for u in us),
                           tuple(np.zeros(u.shape + (n,)) for u in us)))


@partial(jax.jit, static_argnums=(0, 1))
def inner_solve(problem, variables: OuterVariables, v, data, us, opts: ILQROptions, xs, L):
    """iLQR at the timing ``v`` (Algorithm 1, lines 4-6), warm-started from the closed-loop
    rollout of the previous feedback law ``u = us + L (x - xs)`` at the new durations (the
    controls keep their step index while the grid stretches). With ``L = 0``
    (:func:`zero_policy`) that is the open-loop rollout of ``us``; tracking the previous
    trajectory instead saves about a fifth of the inner iterations of the swing
    (benchmarks). With ``opts.max_iter = 0`` it only evaluates the feedback gains at that
    rollout (``ILQROptions.final_gains``)."""
    d = unpack(variables, v, data)
    zeros = tuple(jnp.zeros_like(u) for u in us)
    first = init_from_rollout(problem, *forward_pass(problem, d, xs, us, zeros, L, 0.0), opts)
    return ilqr_loop(problem, d, first, opts)


INNER_ACCURACY = 0.1
"""An inner solve of an outer step ``s`` from a timing with gradient ``g`` may stop once the
reduction its model still predicts is below ``INNER_ACCURACY * |g . s|``, the first-order
change of :math:`J^*` the step is expected to make: the outer loop then compares costs (and
takes gradients) that are accurate for the decision it makes with them (issue 15 item 3)."""


def inner_options(update, opts: ILQROptions, s, settings: OuterSettings, cost_ref,
                  g=None) -> ILQROptions:
    """Options of an inner solve reached by the outer step ``s`` from a timing of cost
    ``cost_ref`` and gradient ``g``: once its cost is below ``cost_ref`` (the step will be
    accepted: the inner solve only lowers the cost further) the solve may stop at the looser
    tolerance ``min(inexact_tol, INNER_ACCURACY |g . s| / |cost_ref|)`` on its stationarity
    measure (relative to its cost), i.e. once what it can still gain is a small fraction of
    the outer step's predicted first-order change; above ``cost_ref``, it stops as
    ``ABOVE_REFERENCE`` once the reduction its model still predicts is below ``HOPELESS``
    times the gap (the step is rejected on the solve's own measure, not after a full solve),
    else at the full ``tol``. Far from the optimal timing the controls are only a warm
    start; as the steps and the gradient shrink the loose tolerance reaches ``tol``, and the
    outer loop stops only after a step below its own ``tol``, whose inner solve ran at the
    full precision. Without ``g`` (the first solve) the tolerance is ``inexact_tol``.
    Rules with ``inexact_inner = False`` (the paper's gradient step) keep exact solves."""
    opts = opts._replace(final_gains=jnp.asarray(False))   # the outer loop needs no gains
    if not update.inexact_inner:
        return opts
    if s.shape[0] == 0:
        loose = jnp.asarray(0.0)
    elif g is None:
        loose = jnp.asarray(settings.inexact, jnp.float64)
    else:
        ref = jnp.maximum(jnp.abs(cost_ref), 1e-300)
        loose = jnp.minimum(settings.inexact, INNER_ACCURACY * jnp.abs(g @ s) / ref)
        # warm-started from the previous solution: no damping onset (mu starts at 0; the
        # first solve from the user's guess keeps mu_init)
        opts = opts._replace(mu_init=jnp.zeros_like(opts.mu_init))
    return opts._replace(early_tol=jnp.where(loose > opts.tol, loose, 0.0),
                         early_below=jnp.asarray(cost_ref, jnp.float64))


INTERRUPT_CHUNK = 4
"""Inner iterations between two polls of a solve's ``should_stop`` (a compute deadline,
:func:`polled_inner_solve`): the most, where ``should_stop`` is a :class:`Deadline`."""


class Deadline:
    """A time limit that a polled solve can plan around (:func:`polled_inner_solve`).

    Called, it says whether the limit is reached, or with ``ahead`` seconds of work still to
    do, whether that work would cross it; once it has said so it keeps saying so
    (``fired``). ``left()`` is the time left. ``step_s`` is the last measured time of one
    inner iteration on its clock, kept from one inner solve to the next.

    With a plain ``should_stop`` the solve polls every :data:`INTERRUPT_CHUNK` iterations,
    so a chunk begun just before the limit runs on whole; with a :class:`Deadline` it runs
    single iterations near the limit and stops before one that would not fit. The same
    holds for the outer derivative evaluations, which no poll can cut: the solve skips one
    whose measured time (``costs``: the least seen, kept by the caller from one solve to
    the next) would cross the limit.

    Why (measured, docs/findings.md session 18): on a 2-core AMD EPYC the multi-swing's
    periodic re-plans of the swing-up's end (about 400 steps) took 106 ms CPU (median)
    against a limit of 65 ms and a lead of 93 ms. What overran was the first outer
    derivatives (with the exact Hessian, 34-45 ms), followed by an outer step stopped at
    once; sized chunks alone left the median at 105 ms. With both, the re-plans took 63 ms
    and were late in 1 run of 100 (100 of 100 before); the success rates moved within
    their run-to-run spread.

    Args:
        clock: a function of no arguments giving seconds (``time.process_time``,
            ``time.perf_counter``).
        at: the limit on that clock (``None``: never; nothing is then measured, e.g. while
            a warm-up compiles).
        costs: a dict the deadline keeps its measurements in (``"start"``: the first
            outer derivatives, with the exact Hessian; ``"step"``: those of an outer
            step), shared by the deadlines of solves of one problem size.
    """

    def __init__(self, clock, at=None, costs=None):
        self.clock, self.at, self.fired, self.step_s = clock, at, False, None
        self.costs = {} if costs is None else costs

    def left(self) -> float:
        return float("inf") if self.at is None else self.at - self.clock()

    def __call__(self, ahead: float = 0.0) -> bool:
        if not self.fired and self.at is not None and self.clock() + ahead > self.at:
            self.fired = True
        return self.fired

    def before(self, kind: str) -> bool:
        """Whether the work ``kind`` (its least measured time) would cross the limit."""
        return self(self.costs.get(kind, 0.0))

    def timed(self, kind: str, work):
        """``work()``, its result waited for and its time kept as ``kind``'s (the least
        seen; only under a limit, so a warm-up's compilation never counts)."""
        t0 = self.clock()
        out = jax.block_until_ready(work())
        if self.at is not None:
            self.costs[kind] = min(self.costs.get(kind, float("inf")), self.clock() - t0)
        return out


def stops_before(should_stop, kind: str) -> bool:
    """``should_stop`` polled before the outer derivative work ``kind``: a :class:`Deadline`
    says whether that work (its least measured time) would cross its limit."""
    return should_stop.before(kind) if isinstance(should_stop, Deadline) else should_stop()


def timed_work(should_stop, kind: str, work):
    """``work()``; under a :class:`Deadline`, waited for and its time kept as ``kind``'s."""
    return should_stop.timed(kind, work) if isinstance(should_stop, Deadline) else work()


@partial(jax.jit, static_argnums=(0, 1))
def _inner_resume(problem, variables, v, data, state: ILQRState, opts: ILQROptions):
    """:func:`~stiffopt.ilqr.ilqr_loop` continued from ``state`` at the timing ``v``."""
    return ilqr_loop(problem, unpack(variables, v, data), state, opts)


def polled_inner_solve(problem, variables, v, data, us, opts, xs, L, should_stop=None):
    """``(inner, stopped)``: :func:`inner_solve`, and with ``should_stop`` (a callable of no
    arguments, e.g. a deadline) run from Python in chunks of :data:`INTERRUPT_CHUNK`
    iterations, polling it between chunks; ``stopped``: it returned true before the solve
    ended, and ``inner`` is the iterate so far (iLQR keeps only cost decreases). The chunks
    are the same iterations as one call (each chunk's cap is a traced ``max_iter``, the
    state carries the rest); the rollout of the warm start is a call of its own, so every
    polled solve runs the continued loop and a warm-up compiles it. Not for traced code.

    With a :class:`Deadline` the chunks are sized to the time left: as many iterations as
    fit, by the deadline's measured time per iteration, at most :data:`INTERRUPT_CHUNK`
    (one, to measure, where nothing is measured yet), and the solve stops before an
    iteration that would cross the limit, so it overruns by at most the error of that
    estimate."""
    if should_stop is None:
        return inner_solve(problem, variables, v, data, us, opts, xs, L), False
    timed = isinstance(should_stop, Deadline)
    cap, done = int(opts.max_iter), 0
    at = lambda k: opts._replace(max_iter=jnp.asarray(k, jnp.asarray(opts.max_iter).dtype))  # noqa: E731
    state = inner_solve(problem, variables, v, data, us, at(0), xs, L)  # the rollout only
    running = jnp.asarray(RUNNING, jnp.int32)
    while int(state.status) == int(Status.MAX_ITERATIONS) and done < cap:
        step = should_stop.step_s if timed else None
        if should_stop(step or 0.0) if timed else should_stop():
            return state, True
        k = INTERRUPT_CHUNK
        if timed:
            k = 1 if step is None else int(max(1, min(k, should_stop.left() // step)))
            t0, before = should_stop.clock(), int(state.iteration)
        done = min(done + k, cap)
        state = _inner_resume(problem, variables, v, data, state._replace(status=running),
                              at(done))
        if timed:
            ran = int(state.iteration) - before     # (fetching it waits for the chunk)
            if ran > 0:
                should_stop.step_s = (should_stop.clock() - t0) / ran
    return state, False


def fd_inner_options(opts: ILQROptions) -> ILQROptions:
    """The inner options of finite-difference mode (:data:`FD_STEPS`): ``opts`` with the
    state-space regularization (:data:`FD_REGULARIZATION`) in place of the control-space
    one, all traced numbers (nothing recompiles)."""
    rc, rs = FD_REGULARIZATION
    return opts._replace(reg_control=jnp.zeros_like(opts.reg_control) + rc,
                         reg_state=jnp.where(opts.reg_state > 0, opts.reg_state, rs))


FD_REGULARIZATION = (0.0, 1.0)
r"""``(reg_control, reg_state)`` of the inner solves in finite-difference mode
(:func:`fd_inner_options`; a ``reg_state`` of the user's own is kept): Tassa's
state-space regularization :math:`\mu B^T B` in :math:`Q_{uu}`, :math:`\mu B^T A` in
:math:`Q_{ux}`. Why: that mode is entered only after two collapses of the outer loop
(the acrobot of the suite), and then every inner solve must reach the full tolerance. With
the control-space :math:`Q_{uu} + \mu I` the acrobot's solves crept to their 200-iteration
cap, their gains shrunk towards an open-loop step as mu grew; with the state-space one the
gains stay stabilizing at any mu (docs/findings.md, session 20). Measured (session 23,
suite acrobot, N = 100): 93 outer / 10422 inner iterations to J 5.824908 at T 3.798 s
before, 70 / 2624 to J 5.826826 at T 3.781 s (a fixed-time solve from that optimum at the
same T ends CONVERGED in 10 iterations at the same J: a stationary point of another branch
of J*(T), 3.3e-4 above the first); the CI acrobot (N = 40) 58 / 2014 before, 58 / 1893
after at the same J. A fixed stationary point does not depend on the regularization; the
path to it does. The analytic phase keeps the default: as a default everywhere the
state-space one took 1.0-2.7x the iterations on the paper's swing (session 20)."""
