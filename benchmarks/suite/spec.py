"""One definition per suite problem, from which every solver's formulation is built.

A :class:`SuiteProblem` holds the problem's math once: per-phase dynamics and running
costs, resets and via-point costs, the terminal and duration costs, the discretization
(integrator, steps), the control bounds, the initial guess and which durations are free.
Its callables are written against a small math namespace ``M`` (``M.sin``, ``M.vec``, ...)
that defaults to JAX (:data:`JNP`), so that stiffopt calls them as they are
(``f(x, u, params)``), and the CasADi peer calls them with :func:`casadi_ops` on CasADi
symbols: the peers solve the same equations, not a re-typed copy of them.

Conventions (those of :mod:`stiffopt.hybrid`): ``x`` ``(n,)``, ``u`` ``(m,)``, the running
cost integrated with the left rectangle rule (``h(x_k, u_k) dt``), zero-order-hold controls,
via costs on the pre-reset state, ``duration_cost(durations (K+1,), params)``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable, Optional, Sequence

import jax.numpy as jnp
import numpy as np

import stiffopt as so

JNP = SimpleNamespace(sin=jnp.sin, cos=jnp.cos, tanh=jnp.tanh, sqrt=jnp.sqrt, floor=jnp.floor,
                      vec=lambda *a: jnp.stack(a))
"""The JAX math namespace (the default ``M`` of every suite callable)."""


def casadi_ops():
    """The same namespace on CasADi symbols (imported lazily: CasADi is a bench extra)."""
    import casadi as ca
    return SimpleNamespace(sin=ca.sin, cos=ca.cos, tanh=ca.tanh, sqrt=ca.sqrt, floor=ca.floor,
                           vec=lambda *a: ca.vertcat(*a))


def sq(v, n):
    """``sum_i v_i^2`` over the first ``n`` entries (works on JAX arrays and CasADi)."""
    return sum(v[i] ** 2 for i in range(n))


def sqdist(x, target, n):
    """``||x[:n] - target[:n]||^2``."""
    return sum((x[i] - target[i]) ** 2 for i in range(n))


@dataclass(frozen=True)
class PhaseSpec:
    """One phase: ``dynamics(x, u, p, M)``, ``running(x, u, p, M)``, steps, nominal duration."""

    dynamics: Callable
    running: Callable
    num_steps: int
    duration: float
    name: str = ""


@dataclass(frozen=True)
class SuiteProblem:
    """A suite problem, defined once.

    Attributes:
        name: row label.
        phases: the phases, in order.
        transitions: one ``(reset, via_cost)`` pair per switch (``None`` entries allowed).
        terminal: ``phi(x, p, M)``.
        state_dim, control_dim: ``n``, ``m``.
        x0: ``(n,)`` initial state.
        params: dict of floats / arrays handed to every callable.
        u_min, u_max: ``(m,)`` bounds or ``None``.
        integrator: ``"euler"`` or ``"rk4"``.
        duration_cost: ``c(durations, p, M)`` or ``None``.
        free_time: optimize every phase duration (bounds: stiffopt's default,
            nominal / 4 ... 4 nominal, the same box for every peer).
        u_init: ``(m,)`` constant initial control guess (every solver starts from it).
        note: one line on where the problem and its numbers come from.
    """

    name: str
    phases: Sequence[PhaseSpec]
    transitions: Sequence[tuple]
    terminal: Callable
    state_dim: int
    control_dim: int
    x0: np.ndarray
    params: dict
    u_min: Optional[np.ndarray] = None
    u_max: Optional[np.ndarray] = None
    integrator: str = "rk4"
    duration_cost: Optional[Callable] = None
    free_time: bool = False
    u_init: Optional[np.ndarray] = None
    note: str = ""

    @property
    def durations(self) -> np.ndarray:
        return np.array([float(p.duration) for p in self.phases])

    @property
    def duration_bounds(self):
        return self.durations / 4.0, self.durations * 4.0

    @property
    def bounded(self) -> bool:
        return self.u_min is not None or self.u_max is not None

    @property
    def guess(self) -> np.ndarray:
        return np.zeros(self.control_dim) if self.u_init is None \
            else np.asarray(self.u_init, dtype=float)

    def peers(self) -> tuple:
        """Which peers apply: IPOPT always; Crocoddyl on fixed-time single-phase problems;
        trajax's (unconstrained) iLQR on those without control bounds."""
        out = ["ipopt"]
        if not self.free_time and len(self.phases) == 1:
            out.append("crocoddyl")
            if not self.bounded:
                out.append("trajax")
        return tuple(out)

    def with_steps(self, steps) -> "SuiteProblem":
        """The same problem with ``steps`` (an int for every phase, or one per phase)."""
        steps = [steps] * len(self.phases) if np.ndim(steps) == 0 else list(steps)
        return dataclasses.replace(self, phases=tuple(
            dataclasses.replace(p, num_steps=int(s)) for p, s in zip(self.phases, steps)))

    def stiffopt_problem(self) -> so.HybridProblem:
        """The :class:`stiffopt.HybridProblem` (the callables with their default ``M``)."""
        return so.HybridProblem(
            [so.Phase(p.dynamics, p.running, p.num_steps, p.duration, p.name)
             for p in self.phases],
            [so.Transition(r, v) for r, v in self.transitions], self.terminal,
            self.state_dim, self.control_dim, x0=np.asarray(self.x0, dtype=float),
            params=self.params, u_min=self.u_min, u_max=self.u_max, integrator=self.integrator,
            duration_cost=self.duration_cost)
