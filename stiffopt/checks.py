"""Input checks: the one error helper of every check (options, temporal options, problems,
config) and the validation of a :class:`~stiffopt.HybridProblem`.

Bad input raises :class:`ValueError` before anything is traced, with one message shape:
``"<argument>: expected <what>, received <value>"`` (:func:`invalid`). A value a user wrote
(a task file's key, a command-line flag) is refused by :func:`not_allowed` in the shape of
the command line's one-line errors: ``"<key>: value <value> is not allowed: expected <what>"``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def invalid(name: str, expected, received) -> ValueError:
    """The :class:`ValueError` for argument ``name`` (to ``raise``)."""
    return ValueError(f"{name}: expected {expected}, received {received}")


def not_allowed(key: str, value, expected: str, error: type = ValueError) -> ValueError:
    """The error for a user's value ``value`` of ``key`` (to ``raise``); ``error``: a
    :class:`ValueError` subclass such as :class:`~stiffopt.config.ConfigError`."""
    return error(f"{key}: value {value!r} is not allowed: expected {expected}")


def is_integer(v, lo, hi=None) -> bool:
    """Whether ``v`` is an integer (not a bool; an integral float such as 5.0, an option read
    back from JSON, allowed) in ``[lo, hi]``: a float like 1.9 or 0.5 is refused, never
    truncated by ``int()`` (``max_iter = 1.5`` ran 2 iterations, ``max_outer = 2.5`` three
    where ``gradient_at_cap`` counted two)."""
    if isinstance(v, (bool, np.bool_, str, bytes)):     # float("5") is 5.0
        return False
    try:
        f = float(v)
    except (TypeError, ValueError, OverflowError):     # 10**400
        return False
    return f.is_integer() and f >= lo and (hi is None or f <= hi)


def is_number(v) -> bool:
    """Whether ``v`` is a real number (not a string, whose ``float()`` would parse it, nor a
    bool), finite or not."""
    if isinstance(v, (bool, np.bool_, str, bytes)):
        return False
    try:
        float(v)
        return True
    except (TypeError, ValueError):
        return False


def _is_finite_number(v) -> bool:
    try:
        return bool(np.isfinite(float(v)))
    except (TypeError, ValueError):
        return False


def _all_numeric(v) -> bool:
    try:
        np.asarray(v, dtype=float)
        return True
    except (TypeError, ValueError):
        return False


def positive_fields(p, fields, name: str, zero_ok: bool = False):
    """Each of ``fields`` of the NamedTuple ``p`` a finite number > 0 (``zero_ok``: >= 0),
    else the :func:`invalid` error naming ``name.field`` (raised)."""
    for f in fields:
        v = float(getattr(p, f))
        if not (np.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
            raise invalid(f"{name}.{f}", f"a finite number {'>=' if zero_ok else '>'} 0", v)


def validate_problem(problem):
    """Check a :class:`~stiffopt.HybridProblem` before anything is traced: types, sizes,
    finite numbers and the output shapes of its callables (by ``jax.eval_shape``).

    Raises:
        ValueError: naming the field, the expected and the received value.
    """
    from . import hybrid

    def bad(arg, expected, received):
        raise invalid(arg, expected, repr(received))

    for name in ("state_dim", "control_dim"):
        v = getattr(problem, name)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            bad(name, "a positive integer", v)
    if len(problem.phases) < 1:
        bad("phases", "at least one Phase", problem.phases)
    for j, ph in enumerate(problem.phases):
        if not isinstance(ph, hybrid.Phase):
            bad(f"phases[{j}]", "a stiffopt.Phase", type(ph).__name__)
        if not callable(ph.dynamics):
            bad(f"phases[{j}].dynamics", "a callable f(x, u, params)", ph.dynamics)
        if not callable(ph.running_cost):
            bad(f"phases[{j}].running_cost", "a callable h(x, u, params)", ph.running_cost)
        if not isinstance(ph.num_steps, (int, np.integer)) or isinstance(ph.num_steps, bool) \
                or ph.num_steps < 1:
            bad(f"phases[{j}].num_steps", "an integer >= 1", ph.num_steps)
        if not _is_finite_number(ph.duration) or float(ph.duration) <= 0:
            bad(f"phases[{j}].duration", "a finite duration > 0 s", ph.duration)
    fi = problem.free_initial
    if not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool)
               and 0 <= i < problem.state_dim for i in fi) or len(set(fi)) != len(fi):
        bad("free_initial", f"distinct state indices in [0, {problem.state_dim})", fi)
    K = len(problem.phases) - 1
    if len(problem.transitions) != K:
        bad("transitions", f"{K} Transition(s) for {K + 1} phase(s)",
            f"{len(problem.transitions)} transition(s)")
    for j, tr in enumerate(problem.transitions):
        if not isinstance(tr, hybrid.Transition):
            bad(f"transitions[{j}]", "a stiffopt.Transition", type(tr).__name__)
        for nm in ("reset", "via_cost"):
            fn = getattr(tr, nm)
            if fn is not None and not callable(fn):
                bad(f"transitions[{j}].{nm}", "a callable or None", fn)
    if not callable(problem.terminal_cost):
        bad("terminal_cost", "a callable phi(x, params)", problem.terminal_cost)
    if problem.integrator not in hybrid.INTEGRATORS:
        bad("integrator", f"one of {hybrid.INTEGRATORS}", problem.integrator)
    for nm in ("duration_cost", "initial_state"):
        fn = getattr(problem, nm)
        if fn is not None and not callable(fn):
            bad(nm, "a callable or None", fn)
    if problem.x0 is None:
        bad("x0", f"an array of shape ({problem.state_dim},)", None)
    x0 = np.asarray(problem.x0, dtype=float) if _all_numeric(problem.x0) else None
    if x0 is None or x0.shape != (problem.state_dim,):
        bad("x0", f"an array of shape ({problem.state_dim},)",
            getattr(np.asarray(problem.x0), "shape", problem.x0))
    if not np.all(np.isfinite(x0)):
        bad("x0", "finite values", x0.tolist())
    lo, hi = problem.bounds()
    if np.any(lo > hi) or np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or \
            np.any(lo == np.inf) or np.any(hi == -np.inf):
        bad("u_min/u_max", "u_min <= u_max elementwise, u_min < inf and u_max > -inf (no "
            "control is left otherwise)", f"u_min={lo.tolist()}, u_max={hi.tolist()}")
    _check_shapes(problem)

def require_float64():
    """Refuse to work with JAX's 64-bit mode off (ValueError): stiffopt turns it on at import,
    and a ``jax.config.update("jax_enable_x64", False)`` after that made every float64 of the
    solver a float32 and failed inside XLA's lowering without a word about why."""
    if not jax.config.jax_enable_x64:
        raise ValueError("jax_enable_x64: expected True (stiffopt computes in float64 and "
                         "turns it on at import), received False: something turned it off "
                         "after `import stiffopt`")


def _check_shapes(problem):
    """Output shapes and dtypes of the callables, from abstract evaluation (no compile)."""
    require_float64()
    n, m = problem.state_dim, problem.control_dim
    x = jax.ShapeDtypeStruct((n,), jnp.float64)
    u = jax.ShapeDtypeStruct((m,), jnp.float64)
    p = problem.params

    def shape_of(fn, *args, what):
        called = {3: f"x of shape ({n},), u of shape ({m},) and params"}.get(
            len(args), f"{'durations' if what == 'duration_cost' else 'x'} of shape "
                       f"{args[0].shape} and params")
        try:
            s = jax.eval_shape(fn, *args)
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise ValueError(f"{what}: calling it with {called} failed: "
                             f"{type(exc).__name__}: {exc}") from exc
        dtype = getattr(s, "dtype", None)
        if dtype is not None and (jnp.issubdtype(dtype, jnp.complexfloating) or (
                jnp.issubdtype(dtype, jnp.floating) and dtype != jnp.float64)):
            # a float32 output fails in the solver's loops with a type error naming no callable
            raise ValueError(f"{what}: expected float64 output (stiffopt computes in float64), "
                             f"received {dtype} (e.g. from jnp.float32 or an array created "
                             f"with dtype=float32)")
        return s

    for j, ph in enumerate(problem.phases):
        s = shape_of(ph.dynamics, x, u, p, what=f"phases[{j}].dynamics")
        if getattr(s, "shape", None) != (n,):
            raise ValueError(f"phases[{j}].dynamics: expected output of shape ({n},), "
                             f"received {getattr(s, 'shape', s)}")
        s = shape_of(ph.running_cost, x, u, p, what=f"phases[{j}].running_cost")
        if getattr(s, "shape", None) != ():
            raise ValueError(f"phases[{j}].running_cost: expected a scalar, received shape "
                             f"{getattr(s, 'shape', s)}")
    for j, tr in enumerate(problem.transitions):
        if tr.reset is not None:
            s = shape_of(tr.reset, x, p, what=f"transitions[{j}].reset")
            if getattr(s, "shape", None) != (n,):
                raise ValueError(f"transitions[{j}].reset: expected output of shape ({n},), "
                                 f"received {getattr(s, 'shape', s)}")
        if tr.via_cost is not None:
            s = shape_of(tr.via_cost, x, p, what=f"transitions[{j}].via_cost")
            if getattr(s, "shape", None) != ():
                raise ValueError(f"transitions[{j}].via_cost: expected a scalar, received "
                                 f"shape {getattr(s, 'shape', s)}")
    s = shape_of(problem.terminal_cost, x, p, what="terminal_cost")
    if getattr(s, "shape", None) != ():
        raise ValueError(f"terminal_cost: expected a scalar, received shape "
                         f"{getattr(s, 'shape', s)}")
    if problem.duration_cost is not None:
        d = jax.ShapeDtypeStruct((len(problem.phases),), jnp.float64)
        s = shape_of(problem.duration_cost, d, p, what="duration_cost")
        if getattr(s, "shape", None) != ():
            raise ValueError(f"duration_cost: expected a scalar c(durations, params) for "
                             f"durations of shape ({len(problem.phases)},), received shape "
                             f"{getattr(s, 'shape', s)}")
    if problem.initial_state is not None:
        s = shape_of(problem.initial_state, x, p, what="initial_state")
        if getattr(s, "shape", None) != (n,):
            raise ValueError(f"initial_state: expected output of shape ({n},), received "
                             f"{getattr(s, 'shape', s)}")


# ------------------------------------------------------------- memory mappings
MAP_WARN = 0.8
"""Fraction of the kernel's limit of memory mappings per process at which
:func:`watch_memory_maps` warns."""


def memory_maps():
    """``(count, limit)``: this process's memory mappings and the kernel's limit
    (``vm.max_map_count``), or ``None`` where ``/proc`` does not say (not Linux)."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            limit = int(f.read())
        with open("/proc/self/maps", "rb") as f:
            count = f.read().count(b"\n")
    except (OSError, ValueError):
        return None
    return count, limit


_WATCH = {"installed": False, "warned": False}


def _after_compile(event: str, duration: float, **kwargs):
    if event != "/jax/core/compile/backend_compile_duration" or _WATCH["warned"]:
        return
    maps = memory_maps()
    if maps is not None and maps[0] > MAP_WARN * maps[1]:
        import warnings
        _WATCH["warned"] = True
        warnings.warn(
            f"this process holds {maps[0]} memory mappings of the {maps[1]} the kernel allows "
            f"(vm.max_map_count): XLA's CPU backend maps the sections of every compiled "
            f"kernel, and at the limit LLVM aborts the process with 'Cannot allocate memory'. "
            f"Raise the limit (sudo sysctl -w vm.max_map_count=262144) or compile fewer "
            f"problem sizes in one process", RuntimeWarning, stacklevel=2)


def watch_memory_maps():
    """After each compilation, warn once per process when the compiled programs fill
    :data:`MAP_WARN` of the memory mappings the kernel allows a process: the multi-swing
    MPC's warm-up compiles enough re-plan variants to reach Linux's default of 65530
    (measured: 61280 mappings 3 min into one warm-up, then the abort of docs/findings.md,
    session 15). Installed by ``import stiffopt`` (a JAX monitoring listener)."""
    if not _WATCH["installed"]:
        jax.monitoring.register_event_duration_secs_listener(_after_compile)
        _WATCH["installed"] = True
