r"""Controls and durations in one iLQR (``TemporalOptions(method="joint")``; beyond the paper).

Algorithm 1 alternates inner solves at fixed timing with outer steps on :math:`J^*(\tau)`;
every outer step re-solves the controls, and on the paper's swing (N = 400) the 8 outer
steps took 70 inner iterations after a first solve of 39, where one fixed-time solve at the
optimal T takes 30 from the same zero controls (measured, 2026-12-19). Here the durations
are instead decisions of the one iLQR, as parameters of a time-scaled problem
(parameterized DDP; Oshin et al. 2022):

* :func:`time_scaled` -- the problem in normalized time: phase ``j`` runs
  :math:`dz/ds = e^{\theta_j} (f_j(x, u), 0)` over ``N_j`` steps of :math:`1/N_j`, with
  running cost :math:`e^{\theta_j} h_j(x, u)`, on the state :math:`z = (x, \theta)`,
  :math:`\theta = \log \tau`; resets and via points act on ``x``, the terminal cost adds
  the duration cost :math:`c(e^\theta)`. Its Euler or RK4 step is the original problem's at
  :math:`\Delta t_j = \tau_j / N_j` (the same arithmetic), so its optimum is Algorithm 1's.
* the free log durations are free components of the first state
  (``HybridProblem.free_initial``): the backward pass steps them from the value function at
  the first node within the duration bounds (:func:`stiffopt.riccati.backward_pass`), the
  forward pass starts from the moved first state and follows every node's feedback on the
  whole :math:`z`, and the local model keeps the second derivatives of the dynamics along
  :math:`\theta` (:func:`stiffopt.phases.parameter_curvature`; without them the curvature
  of :math:`\theta` had the wrong sign from the swing's zero start and the iterations
  crawled, measured).

Everything else is the fixed-time iLQR: its line search, regularization schedule and
termination tests (``CONVERGED`` is first-order stationarity in the controls and the
durations together), its progress callbacks, its compiled step (once per problem
structure; numbers never recompile). The result is returned on the original problem: the
gains of its feedback law are the ``x`` columns of the time-scaled problem's (the
:math:`\theta` rows and columns never enter the ``x`` block of the recursion), the
durations :math:`e^{\theta^*}`.

Limits: durations only (``free_params`` need the outer loop), no ``x_init`` multiple
shooting start of its own (the fixed-time gap-closing solve runs first, as for the outer
loop).
"""
from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from ..driver import EachStep, PackedSummary, ProgressBar, bars_enabled, drive
from ..hybrid import HybridProblem, Phase, ProblemData, Transition
from ..ilqr import ILQRState
from ..solver import (CHUNK, FixedTimeHistory, state_summary, finish, interrupted_stays,
                      jit_chunk, jit_init, make_solution, stop_test, traced_options)
from ..status import Status
from .updates import at_bounds

_CACHE: dict = {}


def time_scaled(problem: HybridProblem, free: tuple) -> HybridProblem:
    """The time-scaled problem of :mod:`this module <stiffopt.temporal.joint>` on the state
    ``(x, log durations)``, the log durations of the phases ``free`` (indices) free first-
    state components. Cached per problem structure, so that solving the same problem again
    (any numbers) reuses its compiled code."""
    key = (problem, tuple(free))
    if key in _CACHE:
        return _CACHE[key]
    n, K1 = problem.state_dim, problem.num_phases

    def dynamics(f, j):
        return lambda z, u, p: jnp.concatenate([jnp.exp(z[n + j]) * f(z[:n], u, p),
                                                jnp.zeros(K1, z.dtype)])

    def running(h, j):
        return lambda z, u, p: jnp.exp(z[n + j]) * h(z[:n], u, p)

    def reset(r):
        return None if r is None else (lambda z, p: jnp.concatenate([r(z[:n], p), z[n:]]))

    def via(c):
        return None if c is None else (lambda z, p: c(z[:n], p))

    def terminal(z, p):
        c = problem.terminal_cost(z[:n], p)
        return c if problem.duration_cost is None else c + problem.duration_cost(
            jnp.exp(z[n:]), p)

    init = None if problem.initial_state is None else (
        lambda z, p: jnp.concatenate([problem.initial_state(z[:n], p), z[n:]]))
    phases = [Phase(dynamics(ph.dynamics, j), running(ph.running_cost, j), ph.num_steps, 1.0,
                    ph.name) for j, ph in enumerate(problem.phases)]
    transitions = [Transition(reset(tr.reset), via(tr.via_cost)) for tr in problem.transitions]
    x0 = np.concatenate([np.asarray(problem.x0, float), np.log(problem.durations)])
    aug = HybridProblem(phases, transitions, terminal, n + K1, problem.control_dim, x0,
                        problem.params, problem.u_min, problem.u_max, problem.integrator,
                        None, init, tuple(n + j for j in free))
    _CACHE[key] = aug
    return aug


def scaled_data(problem: HybridProblem, data: ProblemData, lo, hi) -> ProblemData:
    """The time-scaled problem's numbers: the first state ``(x0, log durations)``, unit
    durations, the free log durations bounded by ``lo, hi`` (log units)."""
    K1 = problem.num_phases
    return ProblemData(jnp.concatenate([data.x0, jnp.log(data.durations)]), jnp.ones(K1),
                       data.params, data.u_min, data.u_max, jnp.asarray(lo, jnp.float64),
                       jnp.asarray(hi, jnp.float64))


def original_state(problem: HybridProblem, state: ILQRState) -> ILQRState:
    """The time-scaled solve's state on the original problem: the ``x`` part of its states
    and gains, its feedforward without the durations' step."""
    n = problem.state_dim
    return state._replace(xs=tuple(x[:, :n] for x in state.xs),
                          l=tuple(state.l[:problem.num_phases]),
                          L=tuple(L[..., :n] for L in state.L))


def durations_of(problem: HybridProblem, state: ILQRState) -> np.ndarray:
    """``(K+1,)`` the durations of a time-scaled solve's first state."""
    return np.exp(np.asarray(state.xs[0][0][problem.state_dim:], dtype=float))


def _joint_row(s, n, _):
    """The history row of a joint iteration: the fixed-time row and the durations (the
    augmented state's last entries at the first node)."""
    row = state_summary(s)
    row["durations"] = jnp.exp(s.xs[0][0][n:])
    return row


_JOINT_ROW = PackedSummary(_joint_row, with_args=True)


def solve_joint(problem, data, us, options, t, variables, settings, callbacks=(),
                progress=None):
    """Controls and the free durations by one iLQR on :func:`time_scaled` (module
    docstring); returns the :class:`~stiffopt.Solution` on ``problem``."""
    if variables.param_names:
        raise ValueError("temporal.method: 'joint' optimizes durations only; expected "
                         "'quasi-newton' with free_params, received "
                         f"free_params={list(variables.param_names)}")
    free = tuple(variables.free_idx)
    aug = time_scaled(problem, free)
    adata = scaled_data(problem, data, settings.lo, settings.hi)
    opts = traced_options(options)
    t0 = time.perf_counter()
    history = FixedTimeHistory()
    n = problem.state_dim

    row = (_JOINT_ROW, (n, ()))         # the compiled chunk's row, and its host side:
    summary = _JOINT_ROW.bind(*row[1])

    cbs = [history]
    progress = bars_enabled() if progress is None else progress
    if progress is True:
        cbs.append(ProgressBar(int(options.max_iter), "joint temporal optimization", "iter",
                               lambda h: {"J": f"{h['cost']:.5g}",
                                          "T": " ".join(f"{d:.4f}" for d in h["durations"])}))
    elif callable(progress):
        cbs.append(EachStep(progress))
    state, status, ahead = drive(lambda u: jit_init(aug, adata, u, opts),
                                 lambda s, k: jit_chunk(aug, row, adata, s, opts, k), us,
                                 cbs + list(callbacks), summary, lookahead=True, chunk=CHUNK)
    state = finish(aug, adata, state, opts, status, ahead, row)
    stopped, status = status, Status(int(state.status))
    durations = durations_of(problem, state)
    final = data._replace(durations=jnp.asarray(durations))
    info = {"solve_time_s": time.perf_counter() - t0, "options": options._asdict(),
            "temporal": t.as_dict(), "outer_iterations": 0, "inner_status": status.name,
            "integrator": problem.integrator, "num_steps": list(problem.num_steps),
            # the outer loop's dJ*/dv has no counterpart here: the durations' last Newton
            # step (log units, at mu = 0, from the final gains' pass) says how stationary
            "gradient": None, "duration_step": np.asarray(state.l[-1].step).tolist(),
            "finite_difference_gradient": False}
    info.update(at_bounds(variables, np.log(durations[list(free)]), settings.lo, settings.hi,
                          durations, data.params))
    status = interrupted_stays(stopped, status, info)
    if status == Status.CONVERGED:
        info["stop_test"] = stop_test(state, options)
    beta = np.asarray(settings.nominal) / durations
    return make_solution(problem, final, original_state(problem, state), options, status,
                         list(history), beta=beta, info=info)


__all__ = ["time_scaled", "solve_joint"]
