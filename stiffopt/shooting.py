r"""Infeasible starts: multiple shooting with feasibility-driven DDP (FDDP).

A swing-up is hard to start from controls alone: the rollout of a zero guess hangs at the
bottom, far from the goal, and the local models along it say little about the way up. With
``stiffopt.solve(problem, x_init=...)`` the solve starts instead from a *state* trajectory
guess -- any per-phase ``(N_j+1, n)`` arrays, e.g. :func:`straight_line_guess` to a goal
state -- together with the control guess. Such a trajectory is not a rollout of its
controls: it has gaps (defects) at its nodes, in every phase, at every phase start
(``x_0^{j+1}`` against the reset of ``x_N^j``) and at the initial state
(:mod:`stiffopt.phases`). The iterations close them, as in Crocoddyl's FDDP (Mastalli et al.
2020, "Crocoddyl: an efficient and versatile framework for multi-contact optimal control",
ICRA):

* the backward pass shifts the value gradient at each node by the gap that arrives there,
  :math:`V_x + V_{xx} \bar f` (:mod:`stiffopt.riccati`), so the step is optimal for the
  linearized dynamics *with* their defects; box limits (the box QP), resets and via points
  are those of the single-shooting pass;
* the forward pass leaves :math:`1 - \alpha` of every gap open,
  :math:`\hat x_{k+1} = F(\hat x_k, \hat u_k) - (1 - \alpha) \bar f_{k+1}`: a full step
  :math:`\alpha = 1` closes all of them exactly (:func:`stiffopt.phases.rollout_phases`);
* the line search compares the actual change of the cost with FDDP's expected reduction,
  which has the gap terms (:func:`stiffopt.phases.expected_reduction`). Closing gaps may
  raise the cost: while they are open a step whose model predicts an increase is accepted
  if the actual increase stays below twice the predicted one (Crocoddyl's
  ``th_acceptnegstep``), and the stagnation counter does not run;
* a solve is never ``CONVERGED`` with gaps open; one that stops with gaps above
  :data:`~stiffopt.phases.GAP_TOL` is reported ``INFEASIBLE`` (its states are shooting
  nodes, not a rollout of its controls).

Once the gaps are closed the iteration is the single-shooting iLQR on the same trajectory.
Without ``x_init`` nothing of this is traced: the state carries no gaps and the solve is the
same computation, bit for bit, as without multiple shooting. Only the structure of
``x_init`` (per-phase shapes) is compiled in; its numbers are traced arguments.

Free timing (:func:`stiffopt.solve_spatiotemporal` with ``x_init``): the outer loop's exact
sensitivities are those of a rollout (the envelope theorem at a converged, feasible inner
solve), so they mean nothing while gaps are open. The choice made here: a fixed-time solve
at the nominal durations from ``x_init`` closes the gaps first, and Algorithm 1 starts from
its controls (whose rollout is that solve's trajectory); if that solve ends with gaps open,
its ``INFEASIBLE`` solution is returned and no outer step is taken.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .checks import invalid
from .hybrid import time_grids
from .ilqr import init_from_rollout
from .phases import GAP_TOL, finite_cost, gaps_of, initial_state, phase_models
from .status import Status


def initial_states(problem, x_init):
    """``x_init`` checked into per-phase ``(N_j+1, n)`` float arrays (``None`` stays ``None``).

    ``x_init`` is a sequence with one ``(N_j+1, n)`` array per phase (for a one-phase
    problem also the ``(N+1, n)`` array itself).

    Raises:
        ValueError: naming ``x_init`` (or ``x_init[j]``), the expected and the received value.
    """
    if x_init is None:
        return None
    if problem.free_initial:
        # the rollout of a free first state starts from its node, not from x0: the gap at
        # the first node would be read as closed where it is not
        raise invalid("x_init", "None with problem.free_initial (a state guess and free "
                      "first-state components together are not supported)", "a state guess")
    n, Ns = problem.state_dim, problem.num_steps
    if len(Ns) == 1 and np.ndim(x_init) == 2:
        x_init = [x_init]
    if not isinstance(x_init, (list, tuple)) or len(x_init) != len(Ns):
        raise invalid("x_init", f"one (N_j+1, {n}) array per phase ({len(Ns)} phase(s))",
                      f"{type(x_init).__name__} of shape {np.shape(x_init)}"
                      if not isinstance(x_init, (list, tuple)) else f"{len(x_init)} item(s)")
    out = []
    for j, (a, N) in enumerate(zip(x_init, Ns)):
        try:
            a = np.asarray(a, dtype=float)
        except (TypeError, ValueError):
            raise invalid(f"x_init[{j}]", f"an array of shape ({N + 1}, {n})",
                          type(a).__name__) from None
        if a.shape != (N + 1, n):
            raise invalid(f"x_init[{j}]", f"shape ({N + 1}, {n})", a.shape)
        if not np.all(np.isfinite(a)):
            raise invalid(f"x_init[{j}]", "finite values", "NaN or inf")
        out.append(jnp.asarray(a))
    return tuple(out)


def straight_line_guess(problem, x_goal, durations=None) -> tuple:
    """A state trajectory guess for ``x_init``: the straight line in time from the initial
    state to ``x_goal`` over the whole movement, sampled on every phase's time grid.

    The line ignores the resets (their gaps are closed by the solve like the others).

    Args:
        problem: the :class:`~stiffopt.HybridProblem`.
        x_goal: ``(n,)`` the state to reach at the final time.
        durations: ``(K+1,)`` phase durations (default the problem's nominal ones).

    Returns:
        per phase ``(N_j+1, n)`` states.
    """
    n = problem.state_dim
    data = problem.data(durations=durations)
    xg = np.asarray(x_goal, dtype=float) if np.ndim(x_goal) == 1 else None
    if xg is None or xg.shape != (n,) or not np.all(np.isfinite(xg)):
        raise invalid("x_goal", f"finite values of shape ({n},)", np.shape(x_goal)
                      if xg is None or xg.shape != (n,) else xg.tolist())
    x0 = np.asarray(initial_state(problem, data), dtype=float)
    d = np.asarray(data.durations, dtype=float)
    return tuple(x0 + (t / d.sum())[:, None] * (xg - x0) for t in time_grids(problem, d))


def init_from_guess(problem, data, us, xs, options):
    """The initial iLQR state of a multiple-shooting solve: the nodes ``xs`` with the
    controls ``us`` (clipped to the bounds), their cost and their gaps; ``NON_FINITE``
    where a gap (the model at a node) is not finite."""
    us = tuple(jnp.clip(u, data.u_min, data.u_max) for u in us)
    gaps = gaps_of(phase_models(problem, data), initial_state(problem, data), xs, us)
    state = init_from_rollout(problem, xs, us, finite_cost(problem, data, xs, us), options)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in gaps]))
    return state._replace(gaps=gaps, status=jnp.where(finite, state.status,
                                                      jnp.int32(int(Status.NON_FINITE))))


jit_init_guess = jax.jit(init_from_guess, static_argnums=0)


def gap_report(gaps, xs):
    """``(closed, largest, (phase, node))`` of host per-phase gaps: whether every gap is
    below :data:`~stiffopt.phases.GAP_TOL` relative to the states' size, the largest
    absolute gap and where it is."""
    g = [np.abs(np.asarray(a, dtype=float)).max(axis=1) for a in gaps]
    j = int(np.argmax([a.max() for a in g]))
    largest = float(g[j].max())
    scale = max(1.0, max(float(np.abs(np.asarray(x)).max()) for x in xs))
    return bool(largest <= GAP_TOL * scale), largest, (j, int(np.argmax(g[j])))


__all__ = ["straight_line_guess", "initial_states"]
