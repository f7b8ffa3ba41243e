r"""Hybrid optimal control problems with time-based switching (paper eqs. 5-11).

A movement is a known sequence of phases :math:`j = 0, \dots, K`. Phase ``j`` runs the
continuous dynamics :math:`\dot x = f_j(x, u)` (eq. 7) for a duration
:math:`\tau_j = T_{j+1} - T_j`, discretized into ``num_steps`` :math:`N_j` equal steps of
length :math:`\Delta t_j = \tau_j / N_j` (eq. 14). Between phase ``j-1`` and ``j`` a reset
map :math:`x(T_j^+) = \Delta^j(x(T_j^-))` (eq. 8) jumps the state, and a via-point cost
:math:`\psi^j(x(T_j^-))` is charged on the pre-jump state. The composite cost is eq. 9,

.. math::
    J = \phi(x(T_f)) + \sum_{j=1}^K \psi^j(x(T_j^-))
        + \sum_j \sum_{k=0}^{N_j-1} h_j(x_k, u_k)\, \Delta t_j + c(\tau),

where :math:`c(\tau)` is an optional cost on the phase durations (e.g. :math:`w_T T_1` of
eq. 44). The running cost is integrated with the left rectangle rule, as in eq. 16.

Conventions:
    * Arrays are float64. ``xs[j]`` has shape ``(N_j + 1, n)``: ``xs[j][0]`` is the
      post-reset state at the start of phase ``j`` and ``xs[j][-1]`` the pre-reset state
      :math:`x(T_{j+1}^-)`. ``us[j]`` has shape ``(N_j, m)``; control ``us[j][k]`` is held
      constant (zero-order hold) over step ``k``.
    * Every user callable takes ``(x, u, params)`` or ``(x, params)``; ``params`` is any
      pytree of arrays (weights, targets, model parameters). Numbers that change between
      solves belong in ``params``, ``x0``, the durations or the bounds: these are passed
      to compiled code as arguments, so changing them never recompiles. The callables and
      the step counts are static: two problems that share them share compiled code.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

# the discretization lives in stiffopt.phases; re-exported here for existing imports
from .phases import (CostBreakdown, apply_reset, discrete_step, initial_state,  # noqa: F401
                     phase_models, rollout_phases, time_steps, trajectory_cost)

Array = Any

INTEGRATORS = ("euler", "rk4")


@dataclass(frozen=True)
class Phase:
    """One continuous phase of a hybrid movement (eq. 7).

    Attributes:
        dynamics: ``f(x, u, params) -> (n,)`` continuous-time dynamics of this phase.
        running_cost: ``h(x, u, params) -> ()`` integrand of the running cost.
        num_steps: number of discretization steps :math:`N_j \\ge 1` (static).
        duration: nominal duration :math:`\\tau_j` in seconds (a number; not static).
        name: label used in tables and plots.
    """

    dynamics: Callable
    running_cost: Callable
    num_steps: int
    duration: float = field(default=1.0, compare=False)
    name: str = field(default="", compare=False)


@dataclass(frozen=True)
class Transition:
    """The switch between two consecutive phases (eqs. 8 and 9).

    Attributes:
        reset: ``Delta(x, params) -> (n,)`` discrete state jump; ``None`` is the identity.
        via_cost: ``psi(x, params) -> ()`` via-point cost on the pre-jump state;
            ``None`` is zero.
    """

    reset: Optional[Callable] = None
    via_cost: Optional[Callable] = None


class ProblemData(NamedTuple):
    """The numbers of a problem, passed to compiled code as traced arguments.

    Attributes:
        x0: ``(n,)`` initial state (before ``initial_state`` is applied).
        durations: ``(K+1,)`` phase durations :math:`\\tau_j`.
        params: user pytree handed to every callable.
        u_min: ``(m,)`` lower control bounds (``-inf`` for none).
        u_max: ``(m,)`` upper control bounds (``+inf`` for none).
        free_lo, free_hi: ``(len(free_initial),)`` bounds of the free components of the
            first state (``HybridProblem.free_initial``), ``None`` where there are none.
    """

    x0: Array
    durations: Array
    params: Any
    u_min: Array
    u_max: Array
    free_lo: Array = None
    free_hi: Array = None


@dataclass(frozen=True)
class HybridProblem:
    """A hybrid optimal control problem with a known phase sequence (eqs. 7-9).

    Only the callables, ``num_steps``, sizes and ``integrator`` take part in equality and
    hashing, so compiled solvers are reused by any problem that differs in numbers only.

    Attributes:
        phases: the ``K+1`` phases.
        transitions: the ``K`` transitions; ``transitions[j]`` sits between ``phases[j]``
            and ``phases[j+1]``.
        terminal_cost: ``phi(x, params) -> ()`` on :math:`x(T_f)`.
        state_dim: ``n``.
        control_dim: ``m``.
        x0: ``(n,)`` initial state.
        params: pytree handed to every callable.
        u_min, u_max: ``(m,)`` control bounds or ``None`` (unbounded).
        integrator: ``"euler"`` (eq. 14, the paper's) or ``"rk4"``.
        duration_cost: optional ``c(durations, params) -> ()``, durations ``(K+1,)``.
        initial_state: optional ``x0_fn(x0, params) -> (n,)``, for initial states that
            depend on optimized parameters (e.g. a servo resting at a constant command).
        free_initial: indices of components of the first state that the solver optimizes
            (static; ``()``: the first state is given). Each must be a parameter the
            dynamics hold constant and ``initial_state`` pass through unchanged; iLQR then
            steps them at the first node from the value function there, within
            ``ProblemData.free_lo`` / ``free_hi``, and takes the second derivatives of the
            dynamics along them (parameterized DDP; :mod:`stiffopt.temporal.joint`, whose
            time-scaled problem carries the log durations this way).
    """

    phases: Sequence[Phase]
    transitions: Sequence[Transition]
    terminal_cost: Callable
    state_dim: int
    control_dim: int
    x0: Array = field(default=None, compare=False)
    params: Any = field(default=None, compare=False)
    u_min: Optional[Array] = field(default=None, compare=False)
    u_max: Optional[Array] = field(default=None, compare=False)
    integrator: str = "euler"
    duration_cost: Optional[Callable] = None
    initial_state: Optional[Callable] = None
    free_initial: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "phases", tuple(self.phases))
        object.__setattr__(self, "free_initial", tuple(self.free_initial))
        object.__setattr__(self, "transitions", tuple(self.transitions))
        from .checks import validate_problem
        validate_problem(self)

    # ------------------------------------------------------------------ accessors
    @property
    def num_phases(self) -> int:
        return len(self.phases)

    @property
    def num_steps(self) -> tuple:
        return tuple(int(ph.num_steps) for ph in self.phases)

    @property
    def durations(self) -> np.ndarray:
        """``(K+1,)`` nominal phase durations."""
        return np.array([float(ph.duration) for ph in self.phases])

    def bounds(self):
        m = self.control_dim

        def one(v, fill, name):
            if v is None:
                return np.full(m, fill)
            a = np.asarray(v, dtype=float)
            if a.shape == ():
                a = np.full(m, float(a))
            if a.shape != (m,):
                raise ValueError(f"{name}: expected shape ({m},), received {a.shape}")
            if np.any(np.isnan(a)):
                raise ValueError(f"{name}: expected numbers, received NaN in {a.tolist()}")
            return a

        return one(self.u_min, -np.inf, "u_min"), one(self.u_max, np.inf, "u_max")

    def data(self, durations=None, params=None, x0=None) -> ProblemData:
        """The problem's numbers as a :class:`ProblemData` (optionally overridden)."""
        lo, hi = self.bounds()
        d = self.durations if durations is None else np.asarray(durations, dtype=float)
        _check_durations(d, self.num_phases, "durations")
        x0 = self.x0 if x0 is None else x0
        x0 = jnp.asarray(x0, dtype=jnp.float64) if isinstance(x0, jax.Array) \
            else np.asarray(x0, dtype=np.float64)
        # a device array's values are not read back (a re-plan's x0, every time)
        _check_x0(x0, self.state_dim, "x0", values=isinstance(x0, np.ndarray))
        free = {"free_lo": np.full(len(self.free_initial), -np.inf),
                "free_hi": np.full(len(self.free_initial), np.inf)} if self.free_initial else {}
        # one host-to-device transfer for all the numbers (one per array cost a re-plan of
        # the hopper some 3 ms: session 23)
        arrays = jax.device_put({"x0": x0, "durations": np.asarray(d, dtype=np.float64),
                                 "u_min": np.asarray(lo, dtype=np.float64),
                                 "u_max": np.asarray(hi, dtype=np.float64), **free})
        if params is not None and params is not self.params:
            check_params_like(params, self.params)
            params = _floats_where_floats(params, self.params)
        return ProblemData(params=normalize_params(self.params if params is None else params),
                           **arrays)

    def replace(self, **changes) -> "HybridProblem":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def _check_durations(d: np.ndarray, num_phases: int, name: str) -> None:
    if d.shape != (num_phases,):
        raise ValueError(f"{name}: expected shape ({num_phases},), received {d.shape}")
    if not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise ValueError(f"{name}: expected finite values > 0, received {d.tolist()}")


def _check_x0(x0, n: int, name: str, values: bool = True) -> None:
    if x0.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), received {x0.shape}")
    if values and not np.all(np.isfinite(x0)):
        raise ValueError(f"{name}: expected finite values, received {np.asarray(x0).tolist()}")


def check_data(problem: "HybridProblem", data: ProblemData, name: str = "data") -> None:
    """Refuse (ValueError, naming ``name`` and the field) numbers that
    :meth:`HybridProblem.data` would not have built: durations not ``(K+1,)`` finite and
    > 0, an ``x0`` not ``(n,)`` finite, bounds not ``(m,)`` with ``u_min <= u_max``, and
    parameters without the structure and shapes of the problem's (a ProblemData made
    otherwise, e.g. by :func:`batch_data` with overrides, failed inside compiled code with
    an error naming nothing, or came back ``NON_FINITE``)."""
    _check_durations(np.asarray(data.durations, dtype=float), problem.num_phases,
                     f"{name}.durations")
    _check_x0(np.asarray(data.x0, dtype=float), problem.state_dim, f"{name}.x0")
    lo, hi = np.asarray(data.u_min, dtype=float), np.asarray(data.u_max, dtype=float)
    m = problem.control_dim
    if lo.shape != (m,) or hi.shape != (m,) or np.any(lo > hi) or np.any(np.isnan(lo)) \
            or np.any(np.isnan(hi)):
        raise ValueError(f"{name}.u_min/u_max: expected shape ({m},) each with u_min <= "
                         f"u_max, received {lo.tolist()} / {hi.tolist()}")
    try:
        check_params_like(data.params, problem.params)
    except ValueError as exc:
        raise ValueError(f"{name}.{exc}") from None


def check_params_like(params, reference):
    """Refuse (ValueError, naming the entry) parameters that do not have the structure and
    the leaf shapes of the problem's own ``reference``: the callables were checked with
    those (:func:`stiffopt.checks.validate`), and another shape fails inside the compiled
    code without a name."""
    got, tree = jax.tree_util.tree_flatten_with_path(params)
    want, ref_tree = jax.tree_util.tree_flatten_with_path(reference)
    if tree != ref_tree:
        raise ValueError(f"params: expected the structure of the problem's params "
                         f"({sorted(map(jax.tree_util.keystr, (k for k, _ in want)))}), "
                         f"received {sorted(map(jax.tree_util.keystr, (k for k, _ in got)))}")
    for (path, a), (_, b) in zip(got, want):
        if np.shape(a) != np.shape(b):
            raise ValueError(f"params{jax.tree_util.keystr(path)}: expected shape "
                             f"{np.shape(b)} (the problem's), received {np.shape(a)}")


def _is_float(v) -> bool:
    """Whether a parameter leaf is a floating-point number or array."""
    dtype = v.dtype if isinstance(v, jax.Array) else np.asarray(v).dtype
    return bool(jnp.issubdtype(dtype, jnp.floating))


def _floats_where_floats(params, reference):
    """``params`` (of ``reference``'s structure) with each integer leaf made float where the
    problem's own leaf is a float: ``10`` for ``10.0`` is the same number, but as an integer
    it is another type to ``jax.jit`` and compiled the solver again (a new user's hip mass,
    session 35; 18 s). A float where the problem has an integer is that integer where it is
    integral (a loaded solution's parameters are floats), refused otherwise (it would be
    rounded or compile again)."""
    got, tree = jax.tree_util.tree_flatten_with_path(params)
    want = jax.tree_util.tree_leaves(reference)
    out = []
    for (path, a), b in zip(got, want):
        if isinstance(a, bool) or isinstance(b, bool) or np.asarray(a).dtype == bool or \
                np.asarray(b).dtype == bool:
            out.append(a)
        elif _is_float(b) and not _is_float(a):
            out.append(np.asarray(a, dtype=np.float64))
        elif _is_float(a) and not _is_float(b):
            # integral floats (a saved solution's parameters come back as floats) are those
            # integers; any other is refused (it would be rounded or compile again)
            arr = np.asarray(a)
            if isinstance(a, jax.Array) or not np.all(np.isfinite(arr)) or \
                    not np.all(arr == np.round(arr)):
                raise ValueError(f"params{jax.tree_util.keystr(path)}: expected an integer "
                                 f"(the problem's {b!r}), received the float {a!r}")
            out.append(arr.astype(np.asarray(b).dtype))
        else:
            out.append(a)
    return jax.tree_util.tree_unflatten(tree, out)


def normalize_params(params):
    """Floating-point leaves as strongly typed float64 arrays.

    A Python float and a float64 array are different abstract types to ``jax.jit`` (weak
    typing), so without this, replacing ``0.01`` by ``jnp.asarray(0.02)`` in ``params`` would
    recompile. Integer and boolean leaves are kept as they are.
    """
    leaves, tree = jax.tree_util.tree_flatten(params)
    host, out = {}, list(leaves)
    for i, v in enumerate(leaves):
        if isinstance(v, jax.Array):
            # already strongly typed float64 (a re-plan's parameters, every time): kept as
            # it is (the conversion below returns the same array, at some 16 us a leaf)
            if v.dtype != jnp.float64 or v.weak_type:
                if jnp.issubdtype(v.dtype, jnp.floating):
                    out[i] = jnp.asarray(v, dtype=jnp.float64)
        elif jnp.issubdtype(np.asarray(v).dtype, jnp.floating) or isinstance(v, float):
            host[i] = np.asarray(v, dtype=np.float64)
    if host:
        for i, a in jax.device_put(host).items():      # one transfer for the host numbers
            out[i] = a
    return jax.tree_util.tree_unflatten(tree, out)


def batch_data(data: ProblemData, size: int, **overrides) -> ProblemData:
    """``data`` repeated along a new leading batch axis of ``size`` (for ``vmap``-ed solves);
    ``overrides`` replace whole fields (already batched), e.g. ``durations=...``."""
    tiled = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (size,) + jnp.shape(a)), data)
    return tiled._replace(**overrides)


# ---------------------------------------------------------------------- discretization
def rollout(problem: HybridProblem, data: ProblemData, us: Sequence[Array]) -> tuple:
    """Open-loop rollout of the hybrid dynamics (eqs. 7-8, discretized; the controls are
    not clipped): :func:`stiffopt.phases.rollout_phases` without a feedback law.

    Args:
        us: per phase ``(N_j, m)`` controls.

    Returns:
        tuple of per-phase ``(N_j + 1, n)`` states.

    Raises:
        ValueError: ``us`` not one ``(N_j, m)`` array per phase (fewer steps rolled a
            shorter phase out, more were ignored, an extra control column was read as
            another control: each a wrong cost without an error).
    """
    steps, m = problem.num_steps, problem.control_dim
    if len(us) != len(steps) or any(np.shape(u) != (N, m) for u, N in zip(us, steps)):
        raise ValueError(f"us: expected one array per phase, of shapes "
                         f"{[(N, m) for N in steps]}, received {[np.shape(u) for u in us]}")
    return rollout_phases(phase_models(problem, data), initial_state(problem, data), us)[0]


def total_cost(problem: HybridProblem, data: ProblemData, us) -> Array:
    """J of the open-loop rollout of ``us`` (a differentiable function of data and us)."""
    return trajectory_cost(problem, data, rollout(problem, data, us), us).total


def switching_times(durations) -> np.ndarray:
    """Switching instants and final time from phase durations (eqs. 31-32): ``(K+1,)``
    array ``[T_1, ..., T_K, T_f]`` with ``T_0 = 0`` (the end time of every phase).
    :attr:`Solution.switching_times <stiffopt.Solution.switching_times>` is this without
    the last entry, and :attr:`~stiffopt.Solution.final_time` the last entry."""
    return np.cumsum(np.asarray(durations, dtype=float))


def time_grids(problem: HybridProblem, durations) -> tuple:
    """Per-phase ``(N_j + 1,)`` time grids starting at :math:`T_j`."""
    return uniform_grids(durations, problem.num_steps)


def uniform_grids(durations, num_steps) -> tuple:
    """Per-phase ``(N_j + 1,)`` uniform time grids of ``num_steps[j]`` steps starting at
    :math:`T_j` (:func:`time_grids` of a problem's step counts; :func:`stiffopt.io.load`
    checks a saved solution's grids against them)."""
    durations = np.asarray(durations, dtype=float)
    starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    return tuple(s + np.linspace(0.0, d, n + 1)
                 for s, d, n in zip(starts, durations, num_steps))
