"""Public entry points of the temporal optimization: one problem, or a batch of them.

From a state guess (``x_init``, multiple shooting) the outer loop starts only once the gaps
are closed: its exact sensitivities (:mod:`~stiffopt.temporal.sensitivities`) are those of
a feasible rollout, so a fixed-time FDDP solve at the nominal durations closes the gaps
first and Algorithm 1 starts from its controls (:mod:`stiffopt.shooting`).
"""
from __future__ import annotations

import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from ..driver import EachStep, History, IterationTable, PackedSummary, ProgressBar, \
    bars_enabled
from ..hybrid import HybridProblem, ProblemData
from ..ilqr import ILQROptions
from ..solver import (HEADER, iteration_row, batch_controls, check_options, initial_controls, interrupted_stays,
                      make_solution, solve, stop_test, traced_options)
from ..status import RUNNING, Status, batch_status
from .loop import OuterState, final_solve, outer_loop, solve_from_python
from .joint import solve_joint
from .options import TemporalOptions, resolve
from .updates import QuasiNewton, at_bounds, outward
from .variables import get_param, jit_unpack, unpack, with_floats


def _outer_row(state: OuterState, variables, data) -> dict:
    """The row of one outer iteration (``Solution.history``)."""
    d = unpack(variables, state.v, data)
    row = {"outer": state.iteration, "cost": state.cost, "durations": d.durations,
           "step": state.step, "inner_iterations": state.inner_iterations}
    for nm in variables.param_names:
        row[nm] = get_param(d.params, nm)
    return row


_OUTER_ROW = PackedSummary(_outer_row, with_args=True)
"""The outer row, made and fetched as one vector by one compiled call (bound to one solve's
variables and data)."""


def _feasibility_info(feasibility) -> dict:
    """``Solution.info["feasibility_solve"]``: the gap-closing solve before the temporal one."""
    return {"iterations": feasibility.iterations, "cost": feasibility.cost,
            "status": feasibility.status.name, "max_gap": feasibility.info.get("max_gap")}


def _table_joint() -> IterationTable:
    return IterationTable(HEADER + "  durations [s]",
                          lambda s, h: iteration_row(s) + "  " + " ".join(f"{x:.5f}"
                                                                 for x in h["durations"]))


def _table(variables) -> IterationTable:
    def line(state, h):
        extra = "  " + " ".join(f"{nm}={h[nm]:.5f}" for nm in variables.param_names) \
            if variables.param_names else ""
        return (f"{h['outer']:5d} {h['cost']:14.8g} {h['step']:9.2e} "
                f"{h['inner_iterations']:6d}  " + " ".join(f"{x:.5f}" for x in h["durations"])
                + extra)
    return IterationTable(f"{'outer':>5} {'cost':>14} {'step':>9} {'inner':>6}  durations [s]"
                          + ("  params" if variables.param_names else ""), line)


def solve_spatiotemporal(problem: HybridProblem, u_init=None, *, x_init=None,
                         temporal: Optional[TemporalOptions] = None,
                         options: Optional[ILQROptions] = None, durations=None, params=None,
                         verbose: bool = False, progress=None, callbacks=(),
                         should_stop=None):
    """Algorithm 1: optimize controls, switching instants and final time together.

    Args:
        problem: the :class:`~stiffopt.HybridProblem` (nominal durations are the start).
        u_init: initial control guess.
        x_init: initial state trajectory guess (per phase ``(N_j+1, n)``, e.g.
            :func:`~stiffopt.straight_line_guess`): a fixed-time multiple-shooting solve at
            the nominal durations closes its gaps first, and Algorithm 1 starts from that
            solve's controls (:mod:`stiffopt.shooting`: the outer sensitivities assume a
            feasible trajectory). If it ends with gaps open, its ``INFEASIBLE`` solution is
            returned.
        temporal: :class:`TemporalOptions` (method, free durations, bounds, ...).
        options: :class:`~stiffopt.ILQROptions` of the inner solves.
        durations, params: override the problem's nominal durations / parameters. The
            default duration box (``temporal.duration_bounds=None``) is a quarter to four
            times *these* durations, so a start away from the problem's nominal ones also
            moves the box (:func:`~stiffopt.solve_multistart` keeps the problem's box for
            every start: give ``duration_bounds`` to compare the two).
        verbose: print one line per outer iteration (installs the
            :class:`~stiffopt.driver.IterationTable` callback).
        progress: ``True`` for a tqdm progress bar over outer iterations, a callable
            ``progress(outer_state)`` called after each iteration, or ``None`` for the
            default of the enclosing :func:`stiffopt.driver.progress_bars` block.
        callbacks: further :class:`~stiffopt.driver.Callback` objects, called with
            ``(outer_state, row)`` after every outer iteration.
        should_stop: a callable of no arguments, e.g. ``lambda: time.process_time() >
            deadline``: polled every :data:`~stiffopt.temporal.inner.INTERRUPT_CHUNK` inner
            iterations (a :class:`~stiffopt.temporal.inner.Deadline`: every chunk of as
            many as fit in its time left, stopping before an iteration that would cross
            it) and before each outer derivative evaluation (with ``method="joint"``:
            after every iteration); where it returns true the solve ends ``INTERRUPTED``
            with the best iterate so far and its feedback law (a compute budget in seconds
            that holds within an inner solve, not only between outer steps:
            :class:`~stiffopt.MPCOptions`).

    Returns:
        :class:`~stiffopt.Solution` with ``durations``, ``beta`` (eq. 29) and the feedback
        law at the optimal timing, from an inner solve at the full iLQR tolerance
        (:func:`~stiffopt.temporal.loop.final_solve`); ``history`` has one entry per outer
        iteration. Status ``CONVERGED``: the last outer step or the trust radius was below
        ``temporal.tol`` at a timing shown stationary (the gradient test of
        :func:`~stiffopt.temporal.updates.stationary`; a collapse elsewhere is
        ``NO_PROGRESS``, after the restarts of :data:`~stiffopt.temporal.loop.MAX_RESTARTS`).
    """
    options = check_options(options)
    if should_stop is not None and not callable(should_stop):
        raise ValueError(f"should_stop: expected None or a callable of no arguments, received "
                         f"{type(should_stop).__name__}")
    data = problem.data(durations=durations, params=params)
    t, variables, update, settings = resolve(problem, temporal, data)
    data = data._replace(params=with_floats(data.params, variables.param_names))
    opts = traced_options(options)
    poller = () if should_stop is None else (EachStep(lambda _: _poll(should_stop)),)
    t0 = time.perf_counter()
    feasibility = None
    if x_init is not None:      # close the gaps at the nominal timing first
        feasibility = solve(problem, u_init, x_init=x_init, options=options,
                            durations=durations, params=params,
                            callbacks=poller)
        if feasibility.status in (Status.INFEASIBLE, Status.NON_FINITE, Status.INTERRUPTED):
            return feasibility
        u_init = feasibility.u
    us = initial_controls(problem, u_init)
    if t.method == "joint":
        sol = solve_joint(problem, data, us, options, t, variables, settings,
                          list(callbacks) + list(poller) + ([_table_joint()] if verbose else []),
                          progress)
        if feasibility is not None:
            sol.iterations += feasibility.iterations
            sol.info["feasibility_solve"] = _feasibility_info(feasibility)
        return sol
    history = History()
    cbs = [history]
    if verbose:
        cbs.append(_table(variables))
    progress = bars_enabled() if progress is None else progress
    if progress is True and not verbose:
        cbs.append(ProgressBar(t.max_outer, "temporal optimization", "outer",
                               lambda h: {"J": f"{h['cost']:.5g}",
                                          "inner": h["inner_iterations"]}))
    elif callable(progress):
        cbs.append(EachStep(progress))
    st, status = solve_from_python(problem, variables, update, data, us, opts, settings,
                                   cbs + list(callbacks), _OUTER_ROW.bind(variables, data),
                                   should_stop, t.gradient_at_cap, t.initial_hessian)
    final = jit_unpack(variables, st.v, data)
    inner, extra, stopped = final_solve(problem, variables, data, st, opts,
                                        resolve=status != Status.INTERRUPTED
                                        and t.final_resolve,
                                        should_stop=should_stop)
    if stopped:     # the final re-solve at the kept timing was cut by should_stop
        status = Status.INTERRUPTED
    inner_status = Status(int(inner.status)) if int(inner.status) != RUNNING \
        else Status.MAX_ITERATIONS
    beta = np.asarray(settings.nominal) / np.asarray(final.durations)
    info = {"solve_time_s": time.perf_counter() - t0, "options": options._asdict(),
            "temporal": t.as_dict(), "outer_iterations": int(st.iteration),
            "inner_status": inner_status.name, "integrator": problem.integrator,
            "num_steps": list(problem.num_steps),
            "gradient": np.asarray(st.grad).tolist(),
            "finite_difference_gradient": bool(st.fd_mode),
            # outer gradients left uncorrected for the inner solves' error (their
            # correction's Riccati pass not positive definite): none silently
            "uncorrected_gradients": int(st.uncorrected),
            "gradient_corrected": bool(st.grad_corrected),
            "outer_hessian": _model_hessian(st)}
    # the variables the loop left on their box: say so (the optimum may lie beyond them)
    info.update(at_bounds(variables, st.v, settings.lo, settings.hi, final.durations,
                          final.params))
    # the gradient's part that a step may follow (the variables pressing on a bound held)
    g = np.asarray(st.grad, dtype=float)
    pressing = np.asarray(outward(st.v, st.grad, settings))
    info["free_gradient_max"] = float(np.max(np.abs(np.where(pressing, 0.0, g)), initial=0.0))
    if inner_status == Status.INDEFINITE_GAINS:
        status = interrupted_stays(status, inner_status, info)
    else:       # the outer status, or the inner one where the outer loop converged on it
        status = batch_status(int(status), int(inner_status))
    if status == Status.CONVERGED:      # which tests fired, outer and inner (the message names them)
        info["stop_test"] = "finite differences" if bool(st.fd_mode) else \
            "quasi-Newton" if isinstance(update, QuasiNewton) else "step"
        info["inner_stop_test"] = stop_test(inner, options)
    if feasibility is not None:
        extra += feasibility.iterations
        info["feasibility_solve"] = _feasibility_info(feasibility)
    return make_solution(problem, final, inner, options, status, list(history), beta=beta,
                         info=info, iterations=int(st.inner_iterations) + extra)


def _model_hessian(st: OuterState):
    """``Solution.info["outer_hessian"]``: the quasi-Newton model's Hessian at the end of the
    outer loop (the inverse of its matrix; the exact Hessian where no step updated it), as
    nested lists, the start of a similar solve (``TemporalOptions.initial_hessian``);
    ``None`` for the gradient rule or where the matrix is not finite or not positive
    definite."""
    Hinv = getattr(st.update, "Hinv", None)
    if Hinv is None:
        return None
    Hinv = np.asarray(Hinv)
    if not np.all(np.isfinite(Hinv)):
        return None
    try:
        H = np.linalg.inv(Hinv)
        H = 0.5 * (H + H.T)
        np.linalg.cholesky(H)       # what initial_hessian requires of it
    except np.linalg.LinAlgError:
        return None
    return H.tolist() if np.all(np.isfinite(H)) else None


def _poll(should_stop):
    """Stop a solve driven by :func:`~stiffopt.driver.drive` (as Ctrl-C does: the best
    state so far, ``INTERRUPTED``) where ``should_stop()``."""
    if should_stop():
        raise KeyboardInterrupt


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
        the batched final :class:`~stiffopt.temporal.loop.OuterState` (``.v``, ``.cost``,
        ``.inner.xs``, ...) and the ``(B, K+1)`` durations. Each element's inner state is
        finished as :func:`solve_spatiotemporal` finishes its one (``final_solve``, one
        element after another with the unbatched compiled solve): re-solved at the full
        iLQR tolerance where the outer loop kept a looser one (unless
        ``temporal.final_resolve`` is off), and its gains ``.inner.L`` computed at its own
        final trajectory (the outer loop's last inner solve left those of the step before);
        ``.inner_iterations`` counts the re-solves. The status of element ``b`` is
        :func:`stiffopt.status.batch_status` of ``.status[b]`` and ``.inner.status[b]``.
    """
    options = check_options(options)
    if mode not in BATCH_MODES:
        raise ValueError(f"mode: expected one of {BATCH_MODES}, received {mode!r}")
    if mode == "auto":
        mode = "loop" if jax.default_backend() == "cpu" else "vmap"
    B, u_init_batch = batch_controls(problem, data_batch, u_init_batch)
    pick = lambda t, b: jax.tree_util.tree_map(lambda a: a[b], t)  # noqa: E731
    # every element's own nominal durations, duration box and parameter bounds (validated
    # one by one: element 0's would stop the others at its box)
    each = [resolve(problem, temporal, pick(data_batch, b)) for b in range(B)]
    t, variables, update = each[0][:3]
    settings_b = [e[3] for e in each]
    if t.initial_hessian is not None:
        raise ValueError("temporal.initial_hessian: expected None in the batched solve (one "
                         "start matrix per element is not supported), received a matrix")
    if t.method == "joint":
        raise ValueError("temporal.method: the batch runs Algorithm 1's outer loop; expected "
                         "'quasi-newton' or 'gradient', received 'joint' (solve the elements "
                         "with solve_spatiotemporal instead)")
    opts = traced_options(options)
    finish = lambda st_b, b: _finished(problem, variables, pick(data_batch, b), st_b,  # noqa: E731
                                       opts, t.final_resolve)
    if mode == "vmap":
        settings = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *settings_b)
        st = _batched_outer(problem, variables, update, data_batch, tuple(u_init_batch), opts,
                            settings)
        one = [finish(pick(st, b), b) for b in range(B)]
    else:
        one = []
        for b in range(B):
            st_b, status = solve_from_python(problem, variables, update, pick(data_batch, b),
                                             tuple(pick(u, b) for u in u_init_batch), opts,
                                             settings_b[b])
            if status == Status.INTERRUPTED:
                raise KeyboardInterrupt
            one.append(finish(st_b, b))
    st = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *one)
    durs = jax.vmap(lambda v, d: unpack(variables, v, d).durations)(st.v, data_batch)
    return st, np.asarray(durs)


def _finished(problem, variables, data, st: OuterState, opts, resolve) -> OuterState:
    """One element's outer state with its inner state finished by ``final_solve`` (the full
    tolerance, the gains at the final trajectory), as a single solve's result is; its cost
    that inner state's, its ``inner_iterations`` counting the re-solve."""
    done, more, _ = final_solve(problem, variables, data, st, opts, resolve=resolve)
    return st._replace(inner=done, cost=done.cost,
                       inner_iterations=st.inner_iterations + jnp.asarray(more, jnp.int32))


def _batched(problem, variables, update, data, us, opts, settings):
    return jax.vmap(lambda d, u, s: outer_loop(problem, variables, update, d, u, opts, s))(
        data, us, settings)


_batched_outer = jax.jit(_batched, static_argnums=(0, 1, 2))
