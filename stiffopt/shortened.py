r"""Shortened problems and shifted plans for the receding-horizon controller (:mod:`stiffopt.mpc`).

The remaining movement from phase ``j`` is the problem of phases ``j..K``
(:func:`suffix_problem`), built from wrappers cached per user callable so that every suffix
of the same structure shares compiled code; its parameters are ``(params, offsets)``, the
offsets carrying the finished phases' durations and the time already spent in phase ``j``
(for a duration cost on the whole movement). :func:`shift_plan` moves a plan to the current
time on the suffix's grids; :func:`closed_loop_controls` runs its feedback law (eq. 27) on the
model from the measured state, and :func:`warm_start` chooses between that and the
plan's feedforward alone: the warm start of a re-plan; :func:`regrid` puts one phase of
a plan on another step count (a coarse tail or look-ahead of the horizon).
:func:`sampled_law` is a plan's law between its nodes; :func:`replan_summary` the
compute-time summary of re-plans.
"""
from __future__ import annotations

import copy
from collections import OrderedDict
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .hybrid import HybridProblem, Phase, Transition, trajectory_cost
from .phases import Law, phase_models, rollout_phases
from .solution import Solution, step_index

# ---------------------------------------------------------------------- suffix problems
_WRAPPED: "OrderedDict" = OrderedDict()
"""The wrappers of :func:`_lift` and :func:`_suffix_duration_cost`, one per user callable
(so that suffix problems compare equal and share compiled code), the least recently used
dropped beyond :data:`WRAPPED_KEPT` (each holds its callable: problems built with fresh
lambdas would otherwise keep every one alive)."""

WRAPPED_KEPT = 1024


def _wrapped(key, make):
    if key not in _WRAPPED:
        _WRAPPED[key] = make()
        while len(_WRAPPED) > WRAPPED_KEPT:
            _WRAPPED.popitem(last=False)
    _WRAPPED.move_to_end(key)
    return _WRAPPED[key]


def _lift(fn, arity):
    """``fn`` on the first element of the suffix's ``(params, offsets)`` (one object per
    ``fn``, so that suffix problems compare equal and share compiled code)."""
    if fn is None:
        return None

    def make():
        if arity == 3:
            def w(x, u, p):
                return fn(x, u, p[0])
        else:
            def w(x, p):
                return fn(x, p[0])
        return w
    return _wrapped((fn, arity), make)


def _suffix_duration_cost(fn, j):
    def make():
        def c(d, p):
            full = p[1].at[j:].add(d)
            return fn(full, p[0])
        return c
    return _wrapped((fn, "duration", j), make)


def step_counts(name: str, counts, num_phases: int, allow_none: bool = False) -> tuple:
    """``counts`` checked as one step count per phase: integers >= 1 (no bools; ``None``
    entries, the problem's own count, where ``allow_none``)."""
    c = tuple(counts) if isinstance(counts, (tuple, list)) else ()
    if len(c) != num_phases or not all(
            (n is None and allow_none) or (isinstance(n, (int, np.integer))
                                           and not isinstance(n, bool) and n >= 1) for n in c):
        own = "; None: the problem's own" if allow_none else ""
        raise ValueError(f"{name}: expected None or {num_phases} integers >= 1 (one per phase"
                         f"{own}), received {counts!r}")
    return tuple(None if n is None else int(n) for n in c)


def suffix_problem(problem: HybridProblem, j: int, steps=None, later=None) -> HybridProblem:
    """The remaining movement from phase ``j`` (phases ``j..K``), parameters
    ``(params, offsets)``, no ``initial_state`` map (the measured state is the state);
    phase ``j`` on ``steps`` steps where given (another structure: compiled once); the
    phases after it on ``later[k]`` steps where given (one entry per phase ``k`` of
    ``problem``, ``None``: its own count): a coarser look-ahead."""
    if not 0 <= j < problem.num_phases:
        raise ValueError(f"j: expected a phase index in 0..{problem.num_phases - 1}, received {j}")
    if steps is not None and not int(steps) >= 1:
        raise ValueError(f"steps: expected None or an integer >= 1, received {steps}")
    later = (None,) * problem.num_phases if later is None else \
        step_counts("later", later, problem.num_phases, allow_none=True)
    phases = [Phase(_lift(ph.dynamics, 3), _lift(ph.running_cost, 3),
                    ph.num_steps if k == j or later[k] is None else later[k],
                    ph.duration, ph.name)
              for k, ph in enumerate(problem.phases) if k >= j]
    if steps is not None:
        phases[0] = Phase(phases[0].dynamics, phases[0].running_cost, int(steps),
                          phases[0].duration, phases[0].name)
    trs = [Transition(_lift(tr.reset, 2), _lift(tr.via_cost, 2))
           for tr in problem.transitions[j:]]
    dc = None if problem.duration_cost is None else \
        _suffix_duration_cost(problem.duration_cost, j)
    offsets = jnp.zeros(problem.num_phases)
    return HybridProblem(phases, trs, _lift(problem.terminal_cost, 2), problem.state_dim,
                         problem.control_dim, x0=np.asarray(problem.x0, dtype=float),
                         params=(problem.params, offsets), u_min=problem.u_min,
                         u_max=problem.u_max, integrator=problem.integrator,
                         duration_cost=dc, initial_state=None)


def repeated_problem(problem: HybridProblem, wrap: Transition, cycles: int,
                     tail_steps=None) -> HybridProblem:
    """``cycles`` copies of a repeating movement back to back (phases ``0..K, 0..K, ...``),
    ``wrap`` the transition from phase ``K`` of one cycle to phase 0 of the next, the
    terminal cost at the end of the last: the horizon of a receding-horizon controller that
    plans past the end of the current cycle. No duration cost (it would be charged on one
    cycle's durations). ``tail_steps``: the step counts of the phases of every cycle after
    the first, one per phase (``None``: the problem's): a coarser tail of the horizon."""
    if int(cycles) < 1:
        raise ValueError(f"cycles: expected an integer >= 1, received {cycles}")
    if problem.duration_cost is not None and int(cycles) > 1:
        raise ValueError("problem: expected no duration_cost for a horizon of several cycles, "
                         "received one")
    if not isinstance(wrap, Transition):
        raise ValueError(f"wrap: expected a stiffopt.Transition, received "
                         f"{type(wrap).__name__}")
    tail = list(problem.phases)
    if tail_steps is not None:
        steps = step_counts("tail_steps", tail_steps, problem.num_phases)
        tail = [Phase(ph.dynamics, ph.running_cost, n, ph.duration, ph.name)
                for ph, n in zip(problem.phases, steps)]
    trs = (list(problem.transitions) + [wrap]) * (int(cycles) - 1) + list(problem.transitions)
    return problem.replace(phases=list(problem.phases) + tail * (int(cycles) - 1),
                           transitions=trs)


def regrid(u, x, L, steps: int):
    """One phase's plan ``(u (N, m), x (N+1, n), L (N, m, n))`` on ``steps`` equal steps of
    the same duration: controls and gains held (zero-order, as the plan applies them),
    states interpolated linearly. The same arrays where ``steps == N``."""
    u, x, L = np.asarray(u), np.asarray(x), np.asarray(L)
    N = u.shape[0]
    if int(steps) == N:
        return u, x, L
    old = np.linspace(0.0, 1.0, N + 1)
    new = np.linspace(0.0, 1.0, int(steps) + 1)
    k = step_index(old, new[:-1])
    return u[k], interp_states(new, old, x), L[k]


def with_x0(problem: HybridProblem, x0) -> HybridProblem:
    """A shallow copy with another ``x0`` (a number: same equality and hash, no validation)."""
    p = copy.copy(problem)
    object.__setattr__(p, "x0", np.asarray(x0, dtype=float))
    return p


# ---------------------------------------------------------------------- warm start
def interp_states(t, tj, x):
    """States ``x`` ``(N+1, n)`` on grid ``tj`` linearly interpolated at ``t`` (a time:
    ``(n,)``; an array of times: ``(len(t), n)``), held at the ends outside the grid."""
    return np.stack([np.interp(t, tj, x[:, i]) for i in range(x.shape[1])], axis=-1)


def shift_plan(sol: Solution, phase: int, t: float, remaining: float, steps=None):
    """``sol``'s law from time ``t`` into its phase ``phase`` on, on the suffix's grids.

    Args:
        sol: a plan; ``phase``: its local phase index; ``t``: time into that phase [s];
        remaining: the new duration of that phase (its ``N`` kept, or ``steps`` steps).

    Returns:
        ``(us, xs, gains, durations)``: per remaining phase ``(N_j, m)``, ``(N_j+1, n)``,
        ``(N_j, m, n)`` and the ``(K+1-phase,)`` durations. Phase ``phase``'s controls and
        gains are the plan's at the new grid's nodes ``t + k * remaining / N`` (zero-order
        hold), its states interpolated linearly; ``t = 0`` with the planned duration gives
        the plan back.
    """
    tj = sol.t[phase] - sol.t[phase][0]
    N = sol.u[phase].shape[0] if steps is None else int(steps)
    grid = t + np.linspace(0.0, remaining, N + 1)
    k = step_index(tj, grid[:-1])
    x_new = interp_states(grid, tj, np.asarray(sol.x[phase]))
    us = (np.asarray(sol.u[phase])[k],) + tuple(np.asarray(u) for u in sol.u[phase + 1:])
    xs = (x_new,) + tuple(np.asarray(x) for x in sol.x[phase + 1:])
    Ls = (np.asarray(sol.gains[phase])[k],) + tuple(np.asarray(L) for L in sol.gains[phase + 1:])
    d = np.concatenate([[remaining], np.asarray(sol.durations[phase + 1:], dtype=float)])
    return us, xs, Ls, d


def _run_law(problem: HybridProblem, data, us, xs, Ls):
    """The law ``(us, xs, Ls)`` from ``data.x0``: the one closed-loop rollout of
    :func:`stiffopt.phases.rollout_phases` (no feedforward step), ``(controls, cost,
    states)``."""
    law = Law(xs, None, Ls, data.u_min, data.u_max)
    xs_cl, u_cl = rollout_phases(phase_models(problem, data), data.x0, us, law)
    return u_cl, trajectory_cost(problem, data, xs_cl, u_cl).total, xs_cl


_closed_loop = jax.jit(_run_law, static_argnums=0)


def _on_device(us, xs, Ls):
    """A law's arrays on the device in one transfer (JAX arrays kept as they are)."""
    return jax.device_put(tuple(tuple(np.asarray(a, dtype=np.float64) if not isinstance(
        a, jax.Array) else a for a in part) for part in (us, xs, Ls)))


def closed_loop_controls(problem: HybridProblem, data, us, xs, Ls, states: bool = False):
    """The feedback law ``(us, xs, Ls)`` run on the model from ``data.x0`` (controls clipped
    to the bounds). One compiled function per structure.

    Returns:
        ``(controls, cost)``: per phase ``(N_j, m)`` applied controls and the rollout's
        cost J (eq. 9); with ``states``, also the per-phase ``(N_j+1, n)`` states.
    """
    u, J, X = _closed_loop(problem, data, *_on_device(us, xs, Ls))
    u, J, X = jax.device_get((u, J, X if states else None))
    out = (tuple(np.asarray(a) for a in u), float(J))
    return out + (tuple(np.asarray(a) for a in X),) if states else out


@partial(jax.jit, static_argnums=0)
def _closed_and_open(problem: HybridProblem, data, us, xs, Ls):
    """:func:`_run_law`'s controls and cost for the law and for its feedforward alone
    (the gains zero), the two rollouts batched (``vmap``): one compiled call."""
    def run(closed):
        return _run_law(problem, data, us, xs, tuple(jnp.where(closed, L, 0.0) for L in Ls))[:2]
    return jax.vmap(run)(jnp.asarray([True, False]))


def warm_start(problem: HybridProblem, data, us, xs, Ls):
    """``(controls, cost)`` of a re-plan's warm start: the feedback law ``(us, xs, Ls)`` run
    on the model from ``data.x0`` (:func:`closed_loop_controls`), or the feedforward ``us``
    alone where that law diverges (NaN) or costs more than the open-loop rollout of ``us``
    (its cost then the open-loop one; a diverging open-loop rollout never replaces a finite
    closed-loop one). Both rollouts run in one compiled call: a re-plan of the multi-swing
    paid 0.7 ms for each as its own call (session 30)."""
    u, J = jax.device_get(_closed_and_open(problem, data, *_on_device(us, xs, Ls)))
    closed_cost, open_cost = float(J[0]), float(J[1])
    if np.isnan(closed_cost) or open_cost < closed_cost:
        return tuple(us), open_cost
    return tuple(np.asarray(a[0]) for a in u), closed_cost


# ---------------------------------------------------------------------- the law, records
REFERENCES = ("hold", "interpolate")


def sampled_law(sol: Solution, phase: int, t: float, x) -> np.ndarray:
    r"""The plan's law (eq. 27) at any time ``t`` into ``phase``, not only at its nodes:
    :math:`u = u_k + L_k (x - x_{ref}(t))` with :math:`u_k, L_k` of the step holding ``t``
    (zero-order hold, as the plan applies them) and :math:`x_{ref}(t)` linear between the
    step's nodes :math:`x_k, x_{k+1}`. At the nodes it is :meth:`Solution.policy` before
    that clips to the control box (the callers clip).

    Why: a law sampled faster than its plan's grid (2 ms against the multi-swing plan's
    10 ms) with the node's state held as reference feeds back the plan's own motion within
    the step, :math:`L_k (x_{opt}(t) - x_{opt,k})`, on an unperturbed robot: at nominal
    parameters the time-indexed multi-swing law then missed the second bar by 95 mm,
    against 11 mm sampled at the plan's rate (docs/findings.md, session msmpc).

    Args:
        sol: a plan; phase: its phase index; t: time into the phase [s] (past its end the
            last step's law, the reference held at the last node); x: ``(n,)`` state.

    Returns:
        ``(m,)`` control (not clipped).
    """
    m = np.shape(sol.u[phase])[1]
    free = (np.full(m, -np.inf), np.full(m, np.inf))
    return sol.policy(phase, t, x, bounds=free, reference="interpolate")


def replan_summary(replans) -> dict:
    """``{"count", "median", "p95", "max" [ms], "budget_exhausted" (fraction)}``, and the
    CPU times' ``"cpu_median", "cpu_p95", "cpu_max"`` [ms] where recorded."""
    ms = np.array([1e3 * r.compute_s for r in replans])
    if not len(ms):         # the same keys, None: no re-plan yet
        return {"count": 0, "median": None, "p95": None, "max": None, "budget_exhausted": 0.0,
                "cpu_median": None, "cpu_p95": None, "cpu_max": None}
    out = {"count": int(len(ms)), "median": float(np.median(ms)),
           "p95": float(np.percentile(ms, 95)), "max": float(ms.max()),
           "budget_exhausted": float(np.mean([r.budget_exhausted for r in replans]))}
    cpu = np.array([1e3 * r.cpu_s for r in replans if getattr(r, "cpu_s", None) is not None])
    if len(cpu):
        out.update(cpu_median=float(np.median(cpu)), cpu_p95=float(np.percentile(cpu, 95)),
                   cpu_max=float(cpu.max()))
    return out


__all__ = ["suffix_problem", "repeated_problem", "regrid", "interp_states", "shift_plan", "closed_loop_controls",
           "warm_start", "sampled_law", "replan_summary"]
