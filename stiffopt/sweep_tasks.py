"""Worker side of ``stiffopt sweep``: solve one task, a chunk of tasks, count compilations.

A task is a validated configuration (:func:`stiffopt.config.validate`), built by
:func:`stiffopt.config.build` and solved with the public solvers
(:func:`~stiffopt.solve_spatiotemporal`, or :func:`~stiffopt.solve` when
``temporal.optimize = false``), exactly as ``stiffopt solve --config`` does; its row holds
the cost, the durations, the optimized parameter ``u2`` (fixed stiffness), the status, the
iterations, the final gripper error and the timings (``task_time_s`` wall, ``cpu_time_s`` this
process's CPU time, all threads).

Compiled code: a worker process (a Dask worker, or the command's own process with
``--workers 0``) lives for the whole sweep, and JAX keeps every compiled program keyed by
the problem's *structure* (:class:`~stiffopt.HybridProblem` equality covers the callables,
step counts and integrator, never the numbers; model parameters, targets, weights and
durations are traced arguments). So a worker compiles once per structure and every later
task of that structure runs the compiled code; with the persistent compilation cache on
(the default, see :mod:`stiffopt`) a new worker on a machine that compiled before loads the
programs from disk. :data:`_STRUCTURES` is this process's cache of the built problems
keyed by structure, with the number of tasks each has served, and every row records how
many XLA programs its task lowered (``compiles``), how many of them came from the
persistent cache (``cache_hits``) and the seconds spent tracing, lowering and compiling
(``compile_time_s``, summed over threads: the outer derivatives compile beside the inner
solve), so that the table shows which task paid for the
compilation (``tests/test_sweep.py`` checks that only a worker's first task of a
structure does).

A task that raises (e.g. a posture the geometry does not allow) returns a row with
``status = "ERROR"`` and the message; the chunk goes on.
"""
from __future__ import annotations

import os
import threading
import time

import numpy as np

from .config import build

ERROR = "ERROR"
"""``status`` of a task that raised (its ``error`` column holds the message)."""

_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
           "/jax/core/compile/backend_compile_duration": "compile"}
_CACHE_HIT = "/jax/compilation_cache/cache_hits"
_COUNTS = {"lowered": 0, "seconds": 0.0, "cache_hits": 0}
_LOCK = threading.Lock()
_LISTENING = False
_STRUCTURES: dict = {}
"""``{problem structure: [first built problem, tasks solved]}`` of this process."""


def _on_event(event, duration, **_):
    kind = _EVENTS.get(event)
    if kind is None:
        return
    with _LOCK:
        _COUNTS["seconds"] += float(duration)
        if kind == "lower":
            _COUNTS["lowered"] += 1


def _on_hit(event, **_):
    if event == _CACHE_HIT:
        with _LOCK:
            _COUNTS["cache_hits"] += 1


def _listen():
    """Register the JAX monitoring listeners once per process (lowered programs, seconds,
    persistent-cache hits)."""
    global _LISTENING
    if not _LISTENING:
        from jax import monitoring
        monitoring.register_event_duration_secs_listener(_on_event)
        monitoring.register_event_listener(_on_hit)
        _LISTENING = True


def _counts():
    with _LOCK:
        return _COUNTS["lowered"], _COUNTS["seconds"], _COUNTS["cache_hits"]


def worker_name() -> str:
    """The Dask worker's name, or ``"local"`` outside a Dask worker."""
    try:
        from distributed import get_worker
        return str(get_worker().name)
    except (ImportError, ValueError):
        return "local"


def _solve(cfg: dict, replay: bool) -> dict:
    from . import solve, solve_spatiotemporal      # the public API (stable across refactors)
    from .simulate import replay as replay_fn
    from .problems import brachiation as bx
    prob, temporal, u0 = build(cfg)
    entry = _STRUCTURES.setdefault(prob, [prob, 0])
    entry[1] += 1
    options = bx.SOLVER_OPTIONS._replace(**cfg.get("solver", {}))
    if temporal is None:
        sol = solve(prob, u0, options=options)
    else:
        sol = solve_spatiotemporal(prob, u0, temporal=temporal, options=options, progress=False)
    u2 = sol.params.get("u2") if isinstance(sol.params, dict) else None
    row = {"J": float(sol.cost), "T_f": float(sol.final_time),
           "durations": np.asarray(sol.durations, dtype=float).tolist(),
           "u2_opt": None if u2 is None else float(np.asarray(u2)),
           "status": sol.status.name, "iterations": int(sol.iterations),
           "outer_iterations": int(sol.info.get("outer_iterations", 0)),
           "final_error_m": bx.gripper_error(sol.x[-1][-1], prob),
           "solve_time_s": float(sol.info["solve_time_s"]), "structure_task": entry[1]}
    if replay:
        row["replay_error_m"] = bx.gripper_error(replay_fn(prob, sol).x[-1][-1], prob)
    return row


def run_task(task: dict, replay: bool = False) -> dict:
    """Solve one task; never raises (but on Ctrl-C).

    Args:
        task: ``{"task": index, "key": hash, "inputs": {column: value}, "config": cfg}``
            (built by :func:`stiffopt.sweep.expand`).
        replay: also replay the commands on the continuous model (``replay_error_m``).

    Returns:
        the result row: ``task``, ``key``, the inputs, then the outputs (module doc).
    """
    _listen()
    n0, s0, h0 = _counts()
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        out, error = _solve(task["config"], replay), ""
    except Exception as exc:  # noqa: BLE001 - a failed task is a row, the sweep goes on
        out, error = {"status": ERROR}, f"{type(exc).__name__}: {exc}".replace("\n", " ")
    n1, s1, h1 = _counts()
    row = {"task": task["task"], "key": task["key"], **task["inputs"], **out}
    row.update(task_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0,
               compiles=n1 - n0, compile_time_s=s1 - s0,
               cache_hits=h1 - h0, worker=worker_name(), pid=os.getpid(), error=error)
    return row


def run_chunk(tasks: list, replay: bool = False) -> list:
    """:func:`run_task` over a chunk, one after another in this process (on a CPU the
    batched solve is slower than this loop: see :func:`stiffopt.solve_spatiotemporal_batch`)."""
    return [run_task(t, replay) for t in tasks]
