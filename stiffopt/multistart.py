r"""Multi-start over phase durations: a global search over timing (issue 15, item 4).

:math:`J^*(\tau)` (the optimal cost at fixed durations) often has several local minima in
:math:`\tau`: a swing-up can pump once or twice, a hop can land early or late. Algorithm 1's
outer loop (:func:`~stiffopt.solve_spatiotemporal`) descends into the valley of its start;
:func:`solve_multistart` starts it from several durations at once, as one batch of
:func:`~stiffopt.solve_spatiotemporal_batch`, and returns the best solution and every
distinct local optimum found.

Starts: a ``(S, K+1)`` array of duration vectors, or ``S`` scale factors log-spaced in
``[1/span, span]`` applied to the nominal durations (every duration scaled together, the
free ones only). All starts share one duration box (``temporal.duration_bounds``; default
nominal / 4 ... 4 nominal, stiffopt's default around the problem's nominal durations), so
that the batch is one compiled program whatever the start values: calls with other start
values (the same count) never recompile.

Two optima are the same when their costs differ by at most ``cost_tol`` (relative, with a
floor of 1) and their durations by at most ``duration_tol`` in :math:`\log\tau`.

To solve one start again on its own, pass the multistart's box:
``solve_spatiotemporal(problem, durations=start, temporal=TemporalOptions(duration_bounds=
(nominal / 4, nominal * 4)))``; without it the single solve centres its default box on
``start`` instead, a different problem where an optimum lies near a bound.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .hybrid import HybridProblem, batch_data
from .ilqr import ILQROptions, Status
from .status import batch_status
from .solution import Solution
from .solver import initial_controls
from .temporal import TemporalOptions, solve_spatiotemporal, solve_spatiotemporal_batch
from .temporal.options import resolve
from .temporal.variables import get_param, unpack


class LocalOptimum(NamedTuple):
    """One distinct local optimum of the timing.

    Attributes:
        cost: J at the optimum.
        durations: ``(K+1,)`` phase durations [s].
        status: the solve's :class:`~stiffopt.Status` (outer, or the inner one where the
            outer loop converged on an unconverged inner solve).
        starts: indices of the starts that ended here.
        gradient: the outer loop's gradient of :math:`J^*` at the optimum (of its best
            start; in ``log tau``, then the free parameters), to tell a stationary point
            from a stop on a bound or by a collapse (``None`` where not given).
        params: ``{path: value}`` of the free parameters (``TemporalOptions.free_params``)
            at the optimum (``{}`` without any; ``None`` where not given). Optima are told
            apart by cost and durations only.
    """

    cost: float
    durations: np.ndarray
    status: Status
    starts: tuple
    gradient: Optional[np.ndarray] = None
    params: Optional[dict] = None


class MultistartResult(NamedTuple):
    """Result of :func:`solve_multistart`.

    Attributes:
        best: the :class:`~stiffopt.Solution` of the best optimum (re-solved from it with
            :func:`~stiffopt.solve_spatiotemporal`, so that it has its feedback law; its
            ``iterations``, ``history``, ``status`` and ``cost`` are that re-solve's, which
            goes on from where the batch's solve stopped: where that solve had not
            converged, ``best.status`` and ``best.cost`` can differ from ``optima[0]``'s;
            its ``beta`` is relative to the problem's nominal durations).
        optima: distinct :class:`LocalOptimum` s, best first (each with the status of its
            best start: a point whose solve did not converge is listed with that status).
        starts: ``(S, K+1)`` the start durations.
        costs: ``(S,)`` the final J of each start (``inf``/NaN where it failed).
        durations: ``(S, K+1)`` the final durations of each start.
        statuses: ``(S,)`` the final :class:`~stiffopt.Status` of each start.
        gradients: ``(S, nv)`` the outer loop's final gradient of :math:`J^*` of each start
            (``log tau`` of the free durations, then the free parameters).
    """

    best: Solution
    optima: list
    starts: np.ndarray
    costs: np.ndarray
    durations: np.ndarray
    statuses: list
    gradients: Optional[np.ndarray] = None


def duration_grid(problem: HybridProblem, num: int = 8, span: float = 3.0,
                  free=None) -> np.ndarray:
    """``(num, K+1)`` starts: the nominal durations times ``num`` factors log-spaced in
    ``[1/span, span]`` (the durations not ``free`` stay nominal)."""
    if not isinstance(num, (int, np.integer)) or isinstance(num, bool) or num < 1:
        raise ValueError(f"starts: expected a positive number of starts, received {num!r}")
    if not np.isfinite(span) or span < 1 or (num > 1 and span == 1):
        raise ValueError(f"span: expected a finite number >= 1 (> 1 for more than one "
                         f"start: span 1 repeats the nominal durations), received {span!r}")
    nominal = problem.durations
    free = np.ones(problem.num_phases, bool) if free is None else np.asarray(free, bool)
    f = np.geomspace(1.0 / span, span, num) if num > 1 else np.ones(1)
    return np.where(free[None, :], nominal[None, :] * f[:, None], nominal[None, :])




def distinct_optima(costs, durations, statuses, cost_tol=1e-3, duration_tol=1e-2,
                    gradients=None, params=None) -> list:
    """Group final points into distinct optima (best first); non-finite costs are dropped
    (they are failures, listed by their status in ``MultistartResult.statuses``)."""
    order = np.argsort(np.where(np.isfinite(costs), costs, np.inf))
    groups = []
    for i in order:
        if not np.isfinite(costs[i]):
            continue
        for g in groups:
            j = g[0]
            if abs(costs[i] - costs[j]) <= cost_tol * max(1.0, abs(costs[j])) and np.max(
                    np.abs(np.log(durations[i]) - np.log(durations[j]))) <= duration_tol:
                g.append(int(i))
                break
        else:
            groups.append([int(i)])
    return [LocalOptimum(float(costs[g[0]]), np.asarray(durations[g[0]]), statuses[g[0]],
                         tuple(g), None if gradients is None else np.asarray(gradients[g[0]]),
                         None if params is None else params[g[0]])
            for g in groups]


def solve_multistart(problem: HybridProblem, starts=8, u_init=None, *, span: float = 3.0,
                     temporal: Optional[TemporalOptions] = None,
                     options: Optional[ILQROptions] = None, mode: str = "auto",
                     cost_tol: float = 1e-3, duration_tol: float = 1e-2) -> MultistartResult:
    """Algorithm 1 from several start durations as one batch; the best and distinct optima.

    Args:
        problem: the :class:`~stiffopt.HybridProblem`.
        starts: the number of log-spaced starts (:func:`duration_grid`), or a ``(S, K+1)``
            array of start durations.
        u_init: the initial control guess of every start (see
            :func:`stiffopt.solver.initial_controls`; the controls keep their step index,
            as in the outer loop).
        span: the grid's largest factor on the nominal durations.
        temporal: :class:`~stiffopt.TemporalOptions`; its ``duration_bounds`` (default
            nominal / 4 ... 4 nominal) must hold every start.
        options: :class:`~stiffopt.ILQROptions` of the inner solves.
        mode: as :func:`~stiffopt.solve_spatiotemporal_batch`.
        cost_tol, duration_tol: when two final points are the same optimum (module doc).

    Returns:
        :class:`MultistartResult`.
    """
    t = TemporalOptions() if temporal is None else temporal
    if not isinstance(t, TemporalOptions):
        raise ValueError(f"temporal: expected stiffopt.TemporalOptions, received "
                         f"{type(t).__name__}")
    nominal = problem.durations
    if t.free is not None and not any(bool(b) for b in t.free):
        raise ValueError(f"temporal.free: expected at least one True (a multistart varies the "
                         f"free durations), received {list(t.free)}")
    if t.duration_bounds is None:
        t = dataclasses.replace(t, duration_bounds=(nominal / 4.0, nominal * 4.0))
    if np.ndim(starts) == 0:
        starts = duration_grid(problem, starts, span, t.free)
    starts = np.asarray(starts, dtype=float)
    K1 = problem.num_phases
    if starts.ndim != 2 or starts.shape[1] != K1 or starts.shape[0] < 1:
        raise ValueError(f"starts: expected an (S, {K1}) array of durations, received shape "
                         f"{starts.shape}")
    lo = np.broadcast_to(np.asarray(t.duration_bounds[0], float), (K1,))
    hi = np.broadcast_to(np.asarray(t.duration_bounds[1], float), (K1,))
    if not np.all(np.isfinite(starts)) or np.any(starts < lo) or np.any(starts > hi):
        raise ValueError(f"starts: expected durations within temporal.duration_bounds "
                         f"[{lo.tolist()}, {hi.tolist()}], received {starts.tolist()}")
    free = np.ones(K1, bool) if t.free is None else np.asarray(t.free, bool)
    held = [j for j in range(K1) if not free[j] and np.any(starts[:, j] != nominal[j])]
    if held:
        # a fixed duration is the problem's: starts that differ there are other problems,
        # whose optima the comparison below would mix
        raise ValueError(f"starts: expected the nominal duration {float(nominal[held[0]])!r} in "
                         f"column {held[0]} (a phase whose duration temporal.free keeps "
                         f"fixed), received {starts[:, held[0]].tolist()}")
    S = starts.shape[0]
    for i in range(S):
        same = [k for k in range(i + 1, S) if np.array_equal(starts[i], starts[k])]
        if same:
            raise ValueError(f"starts: expected distinct start durations, received row {i} "
                             f"repeated in row(s) {same}: {starts[i].tolist()}")
    data = batch_data(problem.data(), S, durations=jnp.asarray(starts))
    us = tuple(jnp.broadcast_to(u, (S,) + u.shape) for u in initial_controls(problem, u_init))
    st, durs = solve_spatiotemporal_batch(problem, data, us, temporal=t, options=options,
                                          mode=mode)
    costs, outer, inner, grads = jax.device_get((st.cost, st.status, st.inner.status, st.grad))
    costs = np.asarray(costs, dtype=float)
    grads = np.asarray(grads, dtype=float)
    statuses = [batch_status(int(o), int(i)) for o, i in zip(outer, inner)]
    _, variables, _, _ = resolve(problem, t, problem.data())
    vs = np.asarray(jax.device_get(st.v), dtype=float)
    pick = lambda d, b: jax.tree_util.tree_map(lambda a: a[b], d)  # noqa: E731
    values = [{name: float(np.asarray(get_param(unpack(variables, jnp.asarray(vs[b]),
                                                        pick(data, b)).params, name)))
               for name in variables.param_names} for b in range(S)]
    optima = distinct_optima(costs, durs, statuses, cost_tol, duration_tol, grads, values)
    if not optima:
        raise FloatingPointError("every start ended with a non-finite cost: "
                                 + ", ".join(s.name for s in statuses))
    b = optima[0].starts[0]
    best = solve_spatiotemporal(problem, tuple(np.asarray(u[b]) for u in st.inner.us),
                                temporal=t, options=options, durations=durs[b], progress=False)
    # the re-solve starts at the optimum's durations; beta (eq. 29) is the problem's
    best.beta = np.asarray(nominal, float) / np.asarray(best.durations, float)
    return MultistartResult(best, optima, starts, costs, np.asarray(durs), statuses, grads)
