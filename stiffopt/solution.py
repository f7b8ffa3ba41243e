"""The result of a solve: trajectories, the feedback law, costs, status and history.

:class:`Solution` holds NumPy arrays only (no tracers), so it can be saved, loaded
(:mod:`stiffopt.io`), printed and replayed. Its :meth:`Solution.policy` is Algorithm 1's
output, :math:`u(x, t) = u_{opt}(t) + L_{opt}(t)(x - x_{opt}(t))`, on the time grid of the
solve (zero-order hold, phase by phase).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .hybrid import switching_times
from .phases import feedback_law
from .status import Status



def step_index(tj, t, rel_eps: float = 1e-6):
    """Index ``k`` of the step of the grid ``tj`` (``(N+1,)``, from 0) whose zero-order hold
    applies at time ``t``: a time on a grid point, up to ``rel_eps`` of a step of round-off,
    belongs to the step that starts there; before the grid the first step, past it the
    last (the one rule of :meth:`Solution.policy`, the MPC's shifted plans and the export).
    ``t`` may be an array of times (then an array of indices)."""
    N = len(tj) - 1
    eps = rel_eps * (tj[1] - tj[0])
    return np.clip(np.searchsorted(tj, np.asarray(t) + eps, side="right") - 1, 0, N - 1)


NEGATIVE_TIME = 1e-9
"""[s] a time since the phase began below ``-NEGATIVE_TIME`` is refused by the policies (one
a rounding error below 0, from a simulator's ``t - t_event``, is the phase's start)."""


def check_policy_arguments(phase, t_in_phase, x, num_phases: int, n: int) -> np.ndarray:
    """``x`` as an ``(n,)`` float array, after refusing (ValueError, naming the argument) a
    phase index outside ``0 .. num_phases - 1``, a time that is not finite or is negative
    (below :data:`NEGATIVE_TIME`) and a state of
    another shape (a NaN state is passed on: the law's NaN is the caller's status to
    report): the arguments of a feedback law's
    ``policy(phase, t_in_phase, x)`` (:meth:`Solution.policy`,
    :meth:`stiffopt.MPCController.policy`)."""
    if isinstance(phase, bool) or not isinstance(phase, (int, np.integer)) or \
            not 0 <= phase < num_phases:
        raise ValueError(f"phase: expected an integer in 0..{num_phases - 1}, received "
                         f"{phase!r}")
    if not np.isfinite(t_in_phase) or t_in_phase < -NEGATIVE_TIME:
        # a negative time (before the phase began) was taken as its first step silently
        raise ValueError(f"t_in_phase: expected a finite time >= 0 [s] since the phase "
                         f"began, received {t_in_phase!r}")
    x = np.asarray(x, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"x: expected a state of shape ({n},), received shape {x.shape}")
    return x


def check_bounds(bounds, m: int):
    """``(lo, hi)``, each ``(m,)``, from a pair of numbers or ``(m,)`` arrays (``None``: no
    bound on that side, returned as -inf / +inf: ``(None, u_max)`` had been ignored whole),
    after refusing (ValueError naming ``bounds``) another shape, a
    NaN or ``lo > hi``: a policy clipped to ``(zeros(2), ones(2))`` for one control returned
    two commands, and one to ``(1, -1)`` the upper bound (a review, session 36)."""
    if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
        raise ValueError(f"bounds: expected a pair (u_min, u_max), received {bounds!r}")
    out = []
    for side, none in zip(bounds, (-np.inf, np.inf)):
        if side is None:        # no bound on that side (feedback_law clips only with both)
            side = none
        try:
            a = np.broadcast_to(np.asarray(side, dtype=float), (m,))
        except (TypeError, ValueError):
            raise ValueError(f"bounds: expected (u_min, u_max), each a number or an "
                             f"({m},) array, received {bounds!r}") from None
        out.append(a)
    lo, hi = out
    if any(np.any(np.isnan(a)) for a in out) or np.any(lo > hi):
        raise ValueError(f"bounds: expected u_min <= u_max, no NaN, received {bounds!r}")
    return lo, hi


def check_grid(sol, problem, name: str = "sol") -> None:
    """Refuse (ValueError, naming ``name``) a solution that is not on ``problem``'s grid:
    another number of phases, or per phase controls other than ``(N_j, m)``, states other
    than ``(N_j+1, n)`` or gains other than ``(N_j, m, n)``. A plan of another step count
    would otherwise run without an error (JAX clamps an out-of-range step index) or compile
    every use anew (the Monte-Carlo rollouts, :class:`stiffopt.MPCController`)."""
    steps = [int(N) for N in problem.num_steps]
    m, n = problem.control_dim, problem.state_dim
    if len(sol.u) != len(steps) or any(
            np.shape(u) != (N, m) or np.shape(x) != (N + 1, n) or np.shape(L) != (N, m, n)
            for u, x, L, N in zip(sol.u, sol.x, sol.gains, steps)):
        raise ValueError(f"{name}: expected a solution of the problem's grid, "
                         f"{len(steps)} phases of {steps} steps, {m} controls and {n} states, "
                         f"received {len(sol.u)} phases of {[np.shape(u)[0] for u in sol.u]} "
                         f"steps, controls of shapes {[np.shape(u)[1:] for u in sol.u]}")


def check_start(sol, problem, params, name: str = "sol") -> None:
    """Refuse (ValueError, naming ``name``) a solution whose first state is not ``problem``'s
    initial state under ``params`` (unless the problem's start is free, or the solution's
    is not finite): a solution of another initial state (a batch element, a shortened
    problem, another x0) replayed or re-planned from this problem's start is another
    movement (:func:`~stiffopt.simulate.replay`, :class:`stiffopt.MPCController`)."""
    from .phases import initial_state
    start = np.asarray(sol.x[0][0], dtype=float)
    if problem.free_initial or not np.all(np.isfinite(start)):
        return
    x0 = np.asarray(initial_state(problem, problem.data(params=params)))
    if not np.allclose(x0, start, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{name}: the problem starts at {x0.tolist()}, the solution at "
                         f"{start.tolist()}: it was solved for another initial state; pass "
                         f"the problem it was solved for")


def check_plan_finite(sol, name: str = "plan") -> None:
    """Refuse (ValueError, naming ``name``) a solution that cannot be a plan: durations not
    finite and > 0, or non-finite states, controls or gains (a controller built from one
    returned controls until a re-plan failed on internals the user never passed)."""
    d = np.asarray(sol.durations, dtype=float)
    if not (np.all(np.isfinite(d)) and np.all(d > 0)):
        raise ValueError(f"{name}: expected finite durations > 0, received {d.tolist()}")
    bad = [f"{k}[{j}]" for k, arrs in (("x", sol.x), ("u", sol.u), ("gains", sol.gains))
           for j, a in enumerate(arrs) if not np.all(np.isfinite(a))]
    if bad:
        raise ValueError(f"{name}: expected finite states, controls and gains, received "
                         f"non-finite values in {', '.join(bad)} (status {sol.status.name})")


@dataclass
class Solution:
    """Optimal trajectory and feedback law of a hybrid problem.

    Attributes:
        x: per phase ``(N_j+1, n)`` states; ``x[j][0]`` is post-reset, ``x[j][-1]`` pre-reset.
        u: per phase ``(N_j, m)`` optimal (feedforward) controls :math:`u_{opt}`.
        gains: per phase ``(N_j, m, n)`` feedback gains :math:`L_{opt}`.
        t: per phase ``(N_j+1,)`` time grids.
        durations: ``(K+1,)`` phase durations.
        cost: total cost J (eq. 9).
        cost_terms: ``{"terminal", "via" (K,), "running" (K+1,), "duration"}``.
        status: a :class:`~stiffopt.Status`.
        message: readable explanation of the status.
        iterations: total iLQR iterations.
        history: one dict per (outer or inner) iteration.
        beta: ``(K+1,)`` temporal scaling factors (eq. 29) relative to the nominal
            durations: a phase's duration is its nominal one divided by its ``beta``
            (:math:`\beta > 1` is faster), or ``None`` for a fixed-time solve.
        params: the parameters used (optimized static parameters included).
        info: free-form extras (solver settings, timing).
        bounds: ``(u_min, u_max)``, each ``(m,)``, the control box the solve respected
            (:meth:`policy` clips its commands to it), or ``None`` where not known.
    """

    x: tuple
    u: tuple
    gains: tuple
    t: tuple
    durations: np.ndarray
    cost: float
    cost_terms: dict
    status: Status
    message: str
    iterations: int
    history: list = field(default_factory=list)
    beta: Optional[np.ndarray] = None
    params: Any = None
    info: dict = field(default_factory=dict)
    bounds: Optional[tuple] = None

    @property
    def switching_times(self) -> np.ndarray:
        """``(K,)`` switching instants :math:`T_1..T_K` (eq. 31): the phase end times of
        :func:`stiffopt.switching_times` without the final time."""
        return switching_times(self.durations)[:-1]

    @property
    def final_time(self) -> float:
        """:math:`T_f` (eq. 32)."""
        return float(np.sum(self.durations))

    @property
    def converged(self) -> bool:
        return self.status == Status.CONVERGED

    def policy(self, phase: int, t_in_phase: float, x, bounds=None,
               reference: str = "hold") -> np.ndarray:
        """Feedback law of phase ``phase`` at time ``t_in_phase`` since the phase began
        (:func:`stiffopt.phases.feedback_law`), clipped to ``bounds = (u_min, u_max)``,
        by default the box the solve respected (:attr:`bounds`; the law
        :math:`u_{opt} + L (x - x_{opt})` of a state away from the plan leaves it, as the
        actuators cannot: it was returned unclipped, session 35).

        ``reference``: the state the law compares ``x`` with within a step. ``"hold"``
        (default, eq. 27 as the solver's forward pass applies it): the step's first node
        :math:`x_{opt,k}`, right at the plan's own sampling (one call per step). Sampled
        faster than the plan's grid (a 1 kHz robot, a 10 ms plan) it feeds back the plan's
        own motion within the step, :math:`L_k (x_{opt}(t) - x_{opt,k})`, and the motion
        drifts off the plan on the nominal model itself (a new user's juggling paddle
        missed its apex by 15 cm at 1 kHz, session 35): there use ``"interpolate"``, the
        reference linear between the step's nodes (the plan's control on the plan's
        trajectory, and the node's law at the nodes; :func:`stiffopt.mpc.sampled_law`).

        Past the planned end of the phase the last gain and control are held. A phase
        index outside ``0 .. K``, a time that is not finite or negative (before the phase
        began, beyond rounding) is refused (ValueError): an index of -1 would silently
        take the last phase, a NaN time the first step.
        """
        if reference not in ("hold", "interpolate"):
            raise ValueError(f"reference: expected 'hold' or 'interpolate', received "
                             f"{reference!r}")
        x = check_policy_arguments(phase, t_in_phase, x, len(self.u), self.x[0].shape[1])
        tj = self.t[phase] - self.t[phase][0]
        k = int(step_index(tj, t_in_phase))
        xr = np.asarray(self.x[phase][k])
        if reference == "interpolate":
            s = float(np.clip((t_in_phase - tj[k]) / (tj[k + 1] - tj[k]), 0.0, 1.0))
            xr = (1.0 - s) * xr + s * np.asarray(self.x[phase][k + 1])
        # the solve's own box as it is (checked once, by the solve); a caller's checked
        lo, hi = (self.bounds or (None, None)) if bounds is None else \
            check_bounds(bounds, self.u[0].shape[1])
        return feedback_law(self.u[phase][k], xr, self.gains[phase][k], x, lo, hi)

    def concatenated(self):
        """``(t, x, u)`` stacked over phases: t ``(sum N_j + K + 1,)``, x likewise,
        u ``(sum N_j,)`` rows (controls on the left end of each step)."""
        return (np.concatenate(self.t), np.concatenate(self.x), np.concatenate(self.u))

    def __str__(self) -> str:
        lines = [f"stiffopt.Solution: {self.status.name} ({self.message})",
                 f"  cost J = {self.cost:.6g}  (terminal {self.cost_terms['terminal']:.4g}, "
                 f"via {np.round(self.cost_terms['via'], 4).tolist()}, running "
                 f"{np.round(self.cost_terms['running'], 4).tolist()}, duration "
                 f"{self.cost_terms['duration']:.4g})",
                 f"  durations {np.round(self.durations, 4).tolist()} s, switching times "
                 f"{np.round(self.switching_times, 4).tolist()} s, final time "
                 f"{self.final_time:.4f} s",
                 f"  iterations {self.iterations}"]
        if self.beta is not None:
            lines.append(f"  beta {np.round(self.beta, 4).tolist()}")
        return "\n".join(lines)

    __repr__ = __str__

