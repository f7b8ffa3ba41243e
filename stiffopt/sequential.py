r"""Sequential, phase-by-phase optimization (paper eqs. 10-11), the baseline of Sects. 5.2, 6.3.

Phase ``j`` is optimized alone with its own cost
:math:`J_j = \psi^j(x(T_j^-)) + \int_{T_{j-1}}^{T_j} h\,dt` (eq. 10; the last phase uses the
terminal cost, eq. 11), starting from the previous phase's final state after the reset.
Where the problem has a duration cost :math:`c(\tau)` (beyond the paper), each phase's
cost also carries it, as a function of that phase's duration with the others held (so
that a phase's duration is chosen against the whole movement's time cost); the phases'
own costs (``info["phase_costs"]``) then add up to more than the composite J, by the
duration cost counted once per phase after the first.
Optionally each phase's duration is optimized too (with the same Algorithm 1). The total
cost reported is the composite cost (eq. 9) of the concatenated result, so it compares
directly with the multi-phase optimum.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import jax.numpy as jnp
import numpy as np

from .hybrid import HybridProblem, Phase, apply_reset, initial_state
from .ilqr import ILQROptions, jit_init
from .status import Status
from .solver import finish, initial_controls, make_solution, solve, traced_options
from .temporal import TemporalOptions, solve_spatiotemporal


@dataclass(frozen=True)
class _ViaAsTerminal:
    fn: Optional[Callable]

    def __call__(self, x, p):
        return jnp.asarray(0.0) if self.fn is None else self.fn(x, p)


@dataclass(frozen=True)
class _PhaseDurationCost:
    """Duration cost of the full problem as a function of one phase's duration."""

    fn: Callable
    index: int

    def __call__(self, d, p):
        return self.fn(p["__durations"].at[self.index].set(d[0]), p["__params"])


@dataclass(frozen=True)
class _Unwrap:
    fn: Callable

    def __call__(self, *args):
        return self.fn(*args[:-1], args[-1]["__params"])


def solve_sequential(problem: HybridProblem, u_init=None, *, optimize_durations: bool = False,
                     temporal: Optional[TemporalOptions] = None,
                     options: Optional[ILQROptions] = None, verbose: bool = False):
    """Optimize each phase in turn (eqs. 10-11); returns a :class:`~stiffopt.Solution` of the
    whole movement and the list of per-phase solutions.

    The status is ``CONVERGED`` where every phase's own solve converged (the concatenation
    is then the sequential method's answer, not a stationary point of the whole movement's
    cost), else the status of the first phase that did not. Ctrl-C, or a phase ending
    ``NON_FINITE``, stops the loop: the phases after it keep their initial controls, and
    ``info["solved_phases"]`` says how many were solved."""
    if problem.free_initial:
        raise ValueError("problem.free_initial: not supported by solve_sequential (each "
                         "phase's sub-problem starts from a fixed state; use solve)")
    if temporal is not None and not optimize_durations:
        raise ValueError("temporal: only with optimize_durations=True (the phases are "
                         "solved at fixed durations otherwise)")
    us0 = initial_controls(problem, u_init)
    durations = problem.durations.copy()
    x = np.asarray(initial_state(problem, problem.data()), dtype=float)
    parts = []
    for j, ph in enumerate(problem.phases):
        if j > 0:
            x = np.asarray(apply_reset(problem.transitions[j - 1], jnp.asarray(x),
                                       problem.params), dtype=float)
        last = j == problem.num_phases - 1
        term = problem.terminal_cost if last else _ViaAsTerminal(problem.transitions[j].via_cost)
        params = {"__params": problem.params, "__durations": jnp.asarray(durations)}
        dc = None if problem.duration_cost is None else _PhaseDurationCost(problem.duration_cost, j)
        sub = HybridProblem([Phase(_Unwrap(ph.dynamics), _Unwrap(ph.running_cost), ph.num_steps,
                                   float(durations[j]), ph.name)], [], _Unwrap(term),
                            problem.state_dim, problem.control_dim, x0=x, params=params,
                            u_min=problem.u_min, u_max=problem.u_max,
                            integrator=problem.integrator, duration_cost=dc)
        if optimize_durations:
            s = solve_spatiotemporal(sub, (np.asarray(us0[j]),), temporal=temporal,
                                     options=options, verbose=verbose)
        else:
            s = solve(sub, (np.asarray(us0[j]),), options=options, verbose=verbose)
        durations[j] = s.durations[0]
        parts.append(s)
        x = s.x[0][-1]
        if s.status in (Status.INTERRUPTED, Status.NON_FINITE):
            break           # Ctrl-C, or a state the next phases cannot start from
    # composite cost (eq. 9) of the concatenated controls, evaluated on the full problem
    # (the phases not solved, after a stop, keep their initial controls)
    opts = options or ILQROptions()
    data = problem.data(durations=durations)
    us = tuple(jnp.asarray(s.u[0]) for s in parts) + tuple(us0[len(parts):])
    st = jit_init(problem, data, us, traced_options(opts))
    # CONVERGED: every phase's own solve converged (eqs. 10-11; the concatenation is not a
    # stationary point of the whole movement's cost, which the multi-phase solve optimizes);
    # else the status of the first phase that did not
    status = next((s.status for s in parts if s.status != Status.CONVERGED), Status.CONVERGED)
    st = finish(problem, data, st, traced_options(opts), status)
    status = Status(int(st.status))
    sol = make_solution(problem, data, st, opts, status,
                        history=[{"phase": j, "cost": s.cost} for j, s in enumerate(parts)],
                        info={"mode": "sequential", "phase_costs": [s.cost for s in parts],
                              "solved_phases": len(parts)},
                        iterations=sum(s.iterations for s in parts))
    return sol, parts
