r"""Replay of optimized commands on the continuous-time model (accurate adaptive ODE solve).

Two kinds of simulation, both with SciPy's ``solve_ivp`` (DOP853 by default):

* :func:`replay` -- time-based switching at the planned instants: open-loop
  :math:`u_{opt}` or the sampled feedback law :math:`u = u_{opt,k} + L_{opt,k}(x(t_k) -
  x_{opt,k})`, held constant over each control interval (as a robot running the plan at
  the control rate would). Returns the trajectory and the cost of the *continuous* motion
  (running cost integrated by the ODE solver alongside the state), to compare with the
  discrete cost of the optimizer.
* :func:`simulate_events` -- state-triggered switching with event detection (``events`` of
  ``solve_ivp``): each phase ends when its guard crosses zero, the reset map is applied and
  the next phase's time-indexed feedback law is re-indexed from that event.

Chattering (a reset that lands on, or across, the next phase's guard, so that events pile up
with no time between them) is a failure, not a run of many short phases: a phase that ends
less than ``min_phase`` after it began (default 1 ms: no flight, stance or swing of the
robots here lasts under 10 ms, and a controller at their 1 kHz rates could not act within
it) stops the simulation with ``failed = True`` and a reason naming the phase, its length
and the time. Reaching ``max_events`` before ``t_end`` is reported as ``capped``.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

from .hybrid import HybridProblem
from .phases import feedback_law, initial_state, phase_models, through_phases
from .solution import Solution, check_start


_COMPILED: "OrderedDict" = OrderedDict()
"""The compiled wrappers of :func:`_compiled`, per user callable and parameter structure,
the least recently used dropped beyond :data:`COMPILED_KEPT` (a wrapper holds its callable:
a cache keyed weakly by the callable would never let it go)."""

COMPILED_KEPT = 64


def _compiled(fn, params):
    """``(jf, flat)``: ``jf(*args, flat) = fn(*args, params)`` compiled once per callable and
    parameter structure, and ``params`` as the one flat array ``flat``
    (``jax.flatten_util.ravel_pytree``; its inverse restores every leaf's dtype). The
    parameters are an argument of the compiled function, not constants baked into it, so
    the simulation of another robot (other numbers, the same structure) runs the code
    compiled for the first (a closure over ``params`` compiled anew at every call: 2-30
    compilations per multi-swing run, and as many more memory mappings of compiled
    kernels, measured in session 27). One flat array, not the pytree: the 39 leaves of the
    multi-swing's parameters passed one by one cost 30 us more per call (measured), paid at
    every right-hand side of the ODE solver."""
    flat, unravel = ravel_pytree(params)
    key = (fn, jax.tree_util.tree_structure(params),
           tuple((np.shape(a), jnp.result_type(a)) for a in jax.tree_util.tree_leaves(params)))
    try:
        hash(key)
    except TypeError:       # an unhashable callable: compiled for this call only
        key = None
    if key not in _COMPILED:
        jf = jax.jit(lambda *a: fn(*a[:-1], unravel(a[-1])))
        if key is None:
            return jf, flat
        _COMPILED[key] = jf
        while len(_COMPILED) > COMPILED_KEPT:
            _COMPILED.popitem(last=False)
    _COMPILED.move_to_end(key)
    return _COMPILED[key], flat


def _numpy_fn(fn, params):
    """``fn(x, u, params)`` compiled (:func:`_compiled`), called with and returning NumPy
    arrays. The arrays go to the compiled function as they are: ``jnp.asarray`` on each
    would dispatch its conversion op by op, which cost 3-4 times the call itself (0.17
    against 0.04 ms per call of a small model, measured), paid at every right-hand side of
    the ODE solver."""
    jf, flat = _compiled(fn, params)
    return lambda x, u: np.asarray(jf(np.asarray(x, dtype=float), np.asarray(u, dtype=float),
                                      flat))


def _numpy_map(fn, params):
    """``fn(x, params)`` (a guard or a reset) compiled as :func:`_numpy_fn`."""
    jf, flat = _compiled(fn, params)
    return lambda x: jf(np.asarray(x, dtype=float), flat)


def _called(fn, params):
    """``fn(x, params)`` called as it is (``EventPhase(compiled=False)``), NumPy in."""
    return lambda x: np.asarray(fn(np.asarray(x, dtype=float), params), dtype=float)


class _NonFinite(Exception):
    """Raised in a right-hand side whose derivative is not finite: SciPy's step-size
    control never ends on a NaN error estimate (``h *= NaN``; the smallest-step test
    compares NaN), so the integration is stopped from inside and reported instead."""


def _finite(dx, t):
    if not np.all(np.isfinite(dx)):
        raise _NonFinite(f"non-finite state derivative at t = {t:.6g} s")
    return dx


@dataclass
class Replay:
    """A replayed motion.

    Attributes:
        t: per phase ``(N_j+1,)`` sample times.
        x: per phase ``(N_j+1, n)`` states at them.
        u: per phase ``(N_j, m)`` applied controls.
        cost: total cost of the continuous motion.
        terminal: its terminal cost.
        via: ``(K,)`` via-point costs.
        running: ``(K+1,)`` running costs (integrated by the ODE solver).
        failed: the motion could not be integrated to its end (a non-finite control or
            state derivative, or the ODE solver's own failure, e.g. a finite-time blow-up);
            the states and controls after that point are NaN, and so are the costs.
        reason: what failed, where and when (``""`` where nothing did).
    """

    t: tuple
    x: tuple
    u: tuple
    cost: float
    terminal: float
    via: np.ndarray
    running: np.ndarray
    failed: bool = False
    reason: str = ""


def replay(problem: HybridProblem, sol: Solution, *, feedback: bool = False,
           method: str = "DOP853", rtol: float = 1e-10, atol: float = 1e-10,
           disturbance: Optional[Callable] = None, params=None) -> Replay:
    """Run the solution's commands on the continuous dynamics with planned switching times.

    Args:
        feedback: apply the sampled feedback law instead of the open-loop commands (either
            clipped to the problem's control bounds, as the robot's actuators would).
        disturbance: optional ``d(t, x) -> (n,)`` added to the state derivative.
        params: parameters for the callables; default ``sol.params`` (pass the problem's
            when the solution was loaded from disk, where structured parameters come back
            as plain dicts).

    Raises:
        ValueError: the solution starts elsewhere than the problem's initial state under
            ``params`` (it was solved for another one: a batch element, a shortened problem).
    """
    p = sol.params if params is None else params
    n = problem.state_dim
    lo, hi = problem.bounds()
    models = phase_models(problem, problem.data(durations=sol.durations)._replace(params=p))

    m = problem.control_dim
    failure = []        # the reason of the first failure; nothing is integrated after it

    def _interval(f, hfun, u, x, t0, t1, where, failure):
        """The ODE solution over one control interval with its running cost, or ``None``
        with the reason appended to ``failure``."""
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(x))):
            failure.append(f"non-finite {'control' if np.all(np.isfinite(x)) else 'state'} "
                           f"at {where}")
            return None

        def rhs(t, z):
            dx = f(z[:n], u)
            if disturbance is not None:
                dx = dx + disturbance(t, z[:n])
            return _finite(np.concatenate([dx, np.atleast_1d(hfun(z[:n], u))]), t)
        try:
            r = solve_ivp(rhs, (t0, t1), np.concatenate([x, [0.0]]), method=method, rtol=rtol,
                          atol=atol)
        except _NonFinite as exc:
            failure.append(f"{exc} in {where}")
            return None
        if r.status < 0:
            failure.append(f"the ODE solver failed in {where} at t = {r.t[-1]:.6g} s: "
                           f"{r.message}")
            return None
        return r

    def run_phase(j, model, x):
        x = np.asarray(x, dtype=float)
        f = _numpy_fn(model.dynamics, p)
        hfun = _numpy_fn(model.running_cost, p)
        tg = sol.t[j]
        traj, uj, run = [x.copy()], [], 0.0
        for k in range(len(tg) - 1):
            u = np.full(m, np.nan)
            if not failure:
                u = feedback_law(sol.u[j][k], sol.x[j][k], sol.gains[j][k], x, lo, hi) \
                    if feedback else np.clip(sol.u[j][k], lo, hi)
                r = _interval(f, hfun, u, x, tg[k], tg[k + 1],
                              f"phase {j}, step {k} (t = {tg[k]:.6g} s)", failure)
            if failure:         # this interval or an earlier one: NaN from here on
                x, run = np.full(n, np.nan), np.nan
                traj.append(x.copy())
                uj.append(u)
                continue
            x = r.y[:n, -1]
            run += r.y[n, -1]
            traj.append(x.copy())
            uj.append(u)
        return jnp.asarray(x), (np.asarray(tg), np.asarray(traj), np.asarray(uj), run)

    check_start(sol, problem, p, "replay")
    x0 = initial_state(problem, problem.data(params=p))
    ts, xs, us, running = zip(*through_phases(models, x0, run_phase))
    via = [float(m.via(jnp.asarray(x[-1]))) for m, x in zip(models[1:], xs[:-1])]
    x = xs[-1][-1]
    terminal = float(problem.terminal_cost(jnp.asarray(x), p))
    dur = 0.0 if problem.duration_cost is None else float(
        problem.duration_cost(jnp.asarray(sol.durations), p))
    total = terminal + float(np.sum(via)) + float(np.sum(running)) + dur
    if failure:         # NaN costs, never the cost of the part that was integrated
        total = terminal = float("nan")
    return Replay(ts, xs, us, total, terminal, np.asarray(via), np.asarray(running),
                  failed=bool(failure), reason=failure[0] if failure else "")


@dataclass
class EventPhase:
    """A phase of a state-triggered simulation.

    Attributes:
        dynamics: ``f(x, u, params)``.
        guard: ``g(x, params) -> ()``; the phase ends when it crosses zero in ``direction``.
        direction: ``-1`` (downwards), ``+1`` (upwards) or ``0`` (either way).
        reset: map applied at that event (or ``None``).
        compiled: the guard and the reset are compiled once (JAX, per callable and
            parameter structure), so they must be pure functions of ``(x, params)``: a
            Python value they read is frozen at its first call (a guard reading a
            threshold that a controller moves kept the first one). ``False``: both are
            called as they are at every evaluation (NumPy in, a number / an array out;
            slower), e.g. a release at the time a re-planning controller now plans:
            ``guard=lambda x, p: t_of(x) - ctrl.phase_end(0), compiled=False``. The
            dynamics are always compiled (pure).
    """

    dynamics: Callable
    guard: Callable
    direction: float
    reset: Optional[Callable] = None
    compiled: bool = True

    def __post_init__(self):
        # SciPy reads any positive number as upwards and any negative one as downwards: a
        # 2.0 meant as something else would be taken silently
        if isinstance(self.direction, bool) or self.direction not in (-1, 0, 1):
            raise ValueError(f"direction: expected -1 (downwards), +1 (upwards) or 0 (either "
                             f"way), received {self.direction!r}")
        if not isinstance(self.compiled, (bool, np.bool_)):
            raise ValueError(f"compiled: expected True or False, received {self.compiled!r}")


def _per_phase(v, P: int, name: str) -> np.ndarray:
    """``v`` as one value per phase: a scalar repeated, or a sequence of ``P`` (another
    length is refused, not a NumPy broadcasting error)."""
    a = np.asarray(v, dtype=float)
    if a.ndim > 1 or (a.ndim == 1 and a.shape[0] != P):
        raise ValueError(f"{name}: expected one value or one per phase ({P}), received "
                         f"shape {a.shape}")
    return np.broadcast_to(a, (P,))


def simulate_events(phases: Sequence[EventPhase], x0, policy: Callable, params, *,
                    t_end: float, max_events: int = 10000, control_dt=1e-3, arm_after=0.0,
                    min_phase=1e-3, failure: Optional[Callable] = None,
                    disturbance: Optional[Callable] = None, done: Optional[Callable] = None,
                    method: str = "DOP853", rtol: float = 1e-9, atol: float = 1e-9):
    """Event-based hybrid simulation with a time-indexed feedback policy.

    Phases cycle in order (``0, 1, ..., P-1, 0, ...``). In each phase the control is the
    sampled ``policy(phase, t_since_phase_start, x)``, held for ``control_dt``.

    Args:
        control_dt: the sampling period, one for all phases or one per phase (the plan's
            control rate of each phase, so that the law is sampled on its own grid).
        arm_after: time into a phase before its guard is watched, one or one per phase
            (a guard already satisfied when a phase starts must not end it at once).
        min_phase: shortest real phase [s], one or one per phase; a phase ended sooner is
            chattering and stops the run as a failure (``0`` turns the check off).
        failure: optional ``fail(x) -> bool`` checked at every sample; stops the run.
        disturbance: optional ``d(t, x, phase) -> (n,)`` added to the state derivative
            (``phase`` the index of the running phase).
        done: optional ``done(phase, t_in_phase, x) -> bool`` (the policy's arguments)
            checked at every sample: ``True`` ends the run there, neither failed nor capped
            (``result["done"]``), e.g. at the end of a last phase that a controller re-times,
            which no guard on the state can tell:
            ``done=lambda j, s, x: j == 3 and s >= ctrl.phase_end(3)``.

    Returns:
        dict with ``t`` ``(S,)``, ``x`` ``(S, n)``, ``u`` ``(S, m)``, ``phase`` ``(S,)``,
        ``events`` (list of ``(t, phase_ended)``), ``event_states`` ``(E, n)`` (the states
        at the events, before their resets), ``phase_durations`` ``(E,)`` (the length of
        each phase an event ended), ``failed`` (bool) / ``reason`` (``"chattering: ..."``,
        ``"non-finite state"``, ``"non-finite control ..."``, ``"non-finite state
        derivative ..."``, ``"the ODE solver failed ..."``, ``"failure condition"`` or
        ``""``), ``capped`` (the run stopped at ``max_events`` events before ``t_end``) and
        ``done`` (``done`` ended it).
        A run that reaches ``t_end`` is neither failed nor capped, whatever phase it is in
        then (``phase[-1]``; a guard that never fired leaves its phase running to
        ``t_end``: compare ``len(events)`` with the events you expect).
    """
    if not np.isfinite(t_end) or t_end <= 0:
        raise ValueError(f"t_end: expected a finite time > 0 [s], received {t_end!r}")
    if isinstance(max_events, bool) or not isinstance(max_events, (int, np.integer)) or \
            max_events < 1:
        raise ValueError(f"max_events: expected an integer >= 1, received {max_events!r}")
    if len(phases) == 0 or not all(isinstance(ph, EventPhase) for ph in phases):
        raise ValueError(f"phases: expected a non-empty sequence of EventPhase, received "
                         f"{[type(ph).__name__ for ph in phases]}")
    x = np.asarray(x0, dtype=float)
    if x.ndim != 1 or not np.all(np.isfinite(x)):
        raise ValueError(f"x0: expected a finite (n,) state, received "
                         f"{x.tolist() if x.size <= 12 else f'shape {x.shape}'}")
    fs = [_numpy_fn(ph.dynamics, params) for ph in phases]
    gs = [_numpy_map(ph.guard, params) if ph.compiled else _called(ph.guard, params)
          for ph in phases]
    resets = [None if ph.reset is None else _numpy_map(ph.reset, params) if ph.compiled
              else _called(ph.reset, params) for ph in phases]
    P = len(phases)
    cdt, arm, tmin = (_per_phase(v, P, nm) for v, nm in (
        (control_dt, "control_dt"), (arm_after, "arm_after"), (min_phase, "min_phase")))
    # (NaN fails every test: arm_after NaN watched no guard, 0 events, not failed)
    if not (np.all(cdt > 0) and np.all(np.isfinite(cdt)) and np.all(arm >= 0)
            and np.all(tmin >= 0)):
        raise ValueError(f"control_dt > 0 (finite), arm_after >= 0 and min_phase >= 0 "
                         f"expected, received {control_dt}, {arm_after}, {min_phase}")
    t, j, t_phase, m = 0.0, 0, 0.0, None
    T, X, U, PH, events, event_states, durations = [t], [x.copy()], [], [j], [], [], []
    failed, reason, finished = False, "", False
    while t < t_end and len(events) < max_events:
        u = np.asarray(policy(j, t - t_phase, x), dtype=float)
        if u.ndim != 1 or (m is not None and u.shape != m):
            raise ValueError(f"policy: expected a (m,) control, received shape {u.shape} at "
                             f"t = {t:.6g} s (phase {j})"
                             + ("" if m is None else f", after {m} before"))
        m = u.shape
        if not np.all(np.isfinite(u)):
            failed, reason = True, f"non-finite control at t = {t:.6g} s (phase {j})"
            break
        # samples on the phase's own grid t_phase + i * dt
        i = np.floor((t - t_phase) / cdt[j] + 1e-9) + 1
        t1 = min(t_phase + i * cdt[j], t_end)
        armed = t - t_phase >= arm[j] - 1e-12

        def ev(tt, z, j=j):
            # checked where SciPy evaluates it (the start of the interval and every step):
            # a NaN guard never crosses zero, so its phase would run on silently
            g = np.asarray(gs[j](np.asarray(z, dtype=float)), dtype=float)
            if g.shape != ():
                raise ValueError(f"phases[{j}].guard: expected a scalar, received shape "
                                 f"{g.shape}")
            if not np.isfinite(g):
                raise _NonFinite(f"non-finite guard at t = {tt:.6g} s")
            return float(g)
        ev.terminal = True
        ev.direction = phases[j].direction

        def rhs(tt, z, u=u, j=j):
            dx = fs[j](z, u)
            if np.shape(dx) != z.shape:
                raise ValueError(f"phases[{j}].dynamics: returned shape {np.shape(dx)} for a "
                                 f"state of shape {z.shape} (x0's)")
            if disturbance is not None:
                d = np.asarray(disturbance(tt, z, j), dtype=float)
                if d.shape != np.shape(dx):
                    raise ValueError(f"disturbance: expected shape {np.shape(dx)}, received "
                                     f"{d.shape} (phase {j})")
                dx = dx + d
            return _finite(dx, tt)

        try:
            r = solve_ivp(rhs, (t, t1), x, method=method, rtol=rtol, atol=atol,
                          events=ev if armed else None)
        except _NonFinite as exc:
            failed, reason = True, f"{exc} (phase {j})"
            break
        if r.status < 0:    # e.g. a finite-time blow-up: t would never advance again
            failed, reason = True, (f"the ODE solver failed at t = {float(r.t[-1]):.6g} s "
                                    f"(phase {j}): {r.message}")
            break
        t, x = float(r.t[-1]), r.y[:, -1].copy()
        if armed and r.status == 1 and len(r.t_events[0]):
            t = float(r.t_events[0][0])
            x = r.y_events[0][0].copy()
            event_states.append(x.copy())
            if resets[j] is not None:
                x = np.asarray(resets[j](x), dtype=float)
                if x.shape != event_states[-1].shape:
                    raise ValueError(f"phases[{j}].reset: expected shape "
                                     f"{event_states[-1].shape}, received {x.shape}")
            events.append((t, j))
            durations.append(t - t_phase)
            if t - t_phase < tmin[j]:
                failed, reason = True, (f"chattering: phase {j} ended {t - t_phase:.2g} s after "
                                        f"it began, at t = {t:.4f} s (minimum {tmin[j]:.2g} s)")
            j = (j + 1) % P
            t_phase = t
        T.append(t)
        X.append(x.copy())
        U.append(u)
        PH.append(j)
        if failed:
            break
        if not np.all(np.isfinite(x)):
            failed, reason = True, "non-finite state"
            break
        if failure is not None and failure(x):
            failed, reason = True, "failure condition"
            break
        if done is not None and done(j, t - t_phase, x):
            finished = True
            break
    U.append(U[-1] if U else np.zeros(0))
    return {"t": np.asarray(T), "x": np.asarray(X), "u": np.asarray(U), "phase": np.asarray(PH),
            "events": events, "event_states": np.asarray(event_states).reshape(-1, len(x)),
            "phase_durations": np.asarray(durations), "failed": failed, "reason": reason,
            "capped": bool(not failed and not finished and len(events) >= max_events
                           and t < t_end), "done": finished}
