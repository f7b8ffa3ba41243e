"""Sweeps of your own problem on Dask: one call of your solve function per set of inputs.

``stiffopt sweep`` (:mod:`stiffopt.sweep`) sweeps the built-in brachiation task from a TOML
file. For a robot of your own, :func:`run` takes the function that builds and solves one
task and the inputs of every task, and gives the same machinery: a Dask ``LocalCluster`` of
single-thread worker processes (or the cluster at ``scheduler``; ``workers=0``: in this
process), one row per task in ``DIR/results.parquet`` and ``DIR/results.csv`` written
atomically as rows arrive, resume (a re-run with the same ``out`` skips the inputs already
solved; ``retry_failed`` solves the ``ERROR`` rows again) and a failed task as a row with
status ``ERROR`` and its message, never a stopped sweep::

    def solve_one(d_target, kappa):             # at module level, or any picklable callable
        problem = make_problem(kappa=kappa)     # your HybridProblem
        return so.solve_spatiotemporal(problem, params={..., "target": d_target},
                                       progress=False)

    from stiffopt import sweep_map
    sweep_map.run(solve_one, sweep_map.grid(d_target=[0.4, 0.5], kappa=[600., 800.]),
                  "out/my_sweep", workers=2)

With ``workers > 0`` (a ``LocalCluster`` of processes) call :func:`run` under
``if __name__ == "__main__":`` in a script: the worker processes import the script again, and
without the guard each starts a cluster of its own (Dask prints "Nanny failed to start").
A row's ``task`` is the index of its inputs in the list of the call that solved it; ``key``
(a hash of the inputs) is what identifies a task across runs.

``solve_one(**inputs)`` returns a :class:`~stiffopt.Solution` (its row: ``J``, ``T_f``,
``durations``, ``status``, ``iterations``, ``outer_iterations``, ``solve_time_s``) or a dict
of numbers, strings and lists (a ``status`` entry, if any, is counted as a solve's). Each
row also holds the task's inputs, its ``key`` (a hash of the inputs), the times, the XLA
programs its call lowered (``compiles``; build one problem structure per worker and only
the first task of each structure compiles) and the worker. Changing only numbers between
tasks never recompiles when the numbers reach the problem as ``params``, durations or x0,
not as constants of new callables (docs/concepts.md).
"""
from __future__ import annotations

import enum
import itertools
import json
import os
import time
from pathlib import Path

import numpy as np

from . import sweep_tasks
from .config import ConfigError
from .io import atomic_write, check_writable

FLUSH_SECONDS = 2.0
RECORD = "sweep_map.json"
"""The file in ``out`` naming the function whose rows the folder holds (a resume into the
folder of another function is refused)."""


def grid(**axes) -> list:
    """Every combination of the values of ``axes`` (the first varying slowest), as a list of
    input dicts: ``grid(a=[1, 2], b=[3, 4])`` gives ``[{"a": 1, "b": 3}, {"a": 1, "b": 4},
    ...]``."""
    for name, values in axes.items():
        if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
            raise ValueError(f"grid: {name}: expected a list of values, received {values!r}")
    names = list(axes)
    return [dict(zip(names, combo)) for combo in itertools.product(*axes.values())]


RESERVED = ("task", "key", "task_time_s", "cpu_time_s", "compiles", "compile_time_s",
            "cache_hits", "worker", "pid", "error")
"""Columns every row has: refused as input names and as result keys (an input ``key``
replaced the row's hash, so a re-run never resumed)."""


def _plain(v):
    """A JSON and Parquet value: NumPy scalars and arrays as Python numbers and lists, an
    enum (a :class:`~stiffopt.Status`) as its name."""
    if isinstance(v, enum.Enum):
        return v.name
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(a) for a in v]
    return v


def _key(inputs: dict) -> str:
    from .sweep import task_key
    return task_key(inputs)


def _row_of(result) -> dict:
    from .solution import Solution
    if isinstance(result, Solution):
        return {"J": float(result.cost), "T_f": float(result.final_time),
                "durations": np.asarray(result.durations, dtype=float).tolist(),
                "status": result.status.name, "iterations": int(result.iterations),
                "outer_iterations": int(result.info.get("outer_iterations", 0)),
                "solve_time_s": float(result.info.get("solve_time_s", float("nan")))}
    if not isinstance(result, dict):
        raise TypeError(f"solve_one: expected a Solution or a dict of results, received "
                        f"{type(result).__name__}")
    return {str(k): _plain(v) for k, v in result.items()}


def run_one(solve_one, task: dict) -> dict:
    """The row of one task: ``solve_one(**inputs)`` summarized (:func:`_row_of`); never raises
    (a task that raises is a row ``ERROR`` with the message), but on Ctrl-C."""
    sweep_tasks._listen()
    n0, s0, h0 = sweep_tasks._counts()
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        out, error = _row_of(solve_one(**task["inputs"])), ""
    except Exception as exc:  # noqa: BLE001 - a failed task is a row, the sweep goes on
        out, error = {"status": sweep_tasks.ERROR}, \
            f"{type(exc).__name__}: {exc}".replace("\n", " ")
    n1, s1, h1 = sweep_tasks._counts()
    clash = sorted(set(out) & (set(task["inputs"]) | set(RESERVED)))
    if clash and not error:
        out, error = {"status": sweep_tasks.ERROR}, (
            f"ValueError: solve_one returned {clash}, which are names of its inputs or of "
            f"the row's own columns {list(RESERVED)}")
    row = {"task": task["task"], "key": task["key"], **task["inputs"], **out}
    row.update(task_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0,
               compiles=n1 - n0, compile_time_s=s1 - s0, cache_hits=h1 - h0,
               worker=sweep_tasks.worker_name(), pid=os.getpid(), error=error)
    return row


def run_chunk(tasks: list, solve_one) -> list:
    """:func:`run_one` over a chunk, one task after another in this process."""
    return [run_one(solve_one, t) for t in tasks]


def _name(fn) -> str:
    mod, qual = getattr(fn, "__module__", None), getattr(fn, "__qualname__", None)
    return f"{mod}.{qual}" if mod and qual else type(fn).__qualname__


def run(solve_one, inputs, out, *, workers=None, scheduler=None, chunk=None,
        retry_failed=False, progress=True, echo=print) -> dict:
    """Solve (or resume) every task of ``inputs`` without a row in ``out``.

    Args:
        solve_one: ``solve_one(**inputs) -> Solution | dict``: builds and solves one task
            (picklable for Dask: a module-level function, or a closure Dask's cloudpickle
            can send; the workers must import what it uses).
        inputs: a list of dicts of input values (numbers, strings, lists), one per task
            (:func:`grid` makes one); equal dicts are refused (they would share a row).
        out: the result folder (``results.parquet``, ``results.csv``, ``sweep_map.json``).
        workers: ``0`` in this process; ``N`` a LocalCluster of ``N`` single-thread worker
            processes; ``None`` one per core (unless ``scheduler``).
        scheduler: address of a running Dask scheduler (``tcp://host:8786``).
        chunk: tasks per Dask task (default: about four chunks per worker, at most 16).
        retry_failed: solve the ``ERROR`` rows again.
        progress: a tqdm bar; echo: where the closing line goes.

    Returns:
        ``{"tasks", "skipped", "solved", "converged", "failed", "statuses", "seconds",
        "out"}`` as :func:`stiffopt.sweep.run`.

    Raises:
        ConfigError: bad arguments, before anything runs.
        KeyboardInterrupt: after writing the rows finished so far.
    """
    from .sweep import check_run_args, solve_and_report
    from .sweep_results import ResultStore
    if not callable(solve_one):
        raise ConfigError(f"solve_one: expected a callable, received {solve_one!r}")
    check_run_args(workers, scheduler, chunk)
    inputs = list(inputs)
    if not inputs or not all(isinstance(d, dict) for d in inputs):
        raise ConfigError("inputs: expected a non-empty list of dicts of input values "
                          "(stiffopt.sweep_map.grid makes one)")
    tasks = []
    for i, d in enumerate(inputs):
        plain = {str(k): _plain(v) for k, v in d.items()}
        taken = sorted(set(plain) & set(RESERVED))
        if taken:
            raise ConfigError(f"inputs[{i}]: {taken} are names of the row's own columns "
                              f"{list(RESERVED)}: rename them")
        try:
            key = _key(plain)
        except TypeError as exc:
            raise ConfigError(f"inputs[{i}]: expected numbers, strings and lists, "
                              f"received {d!r} ({exc})") from None
        tasks.append({"task": i, "key": key, "inputs": plain, "config": {}})
    seen = {}
    for t in tasks:
        if t["key"] in seen:
            raise ConfigError(f"inputs: task {t['task']} repeats task {seen[t['key']]} "
                              f"({t['inputs']}): they would share one row")
        seen[t["key"]] = t["task"]
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {str(out)!r} is not a directory")
    record = {"solve_one": _name(solve_one)}
    kept = out / RECORD
    if kept.is_file() and json.loads(kept.read_text()) != record and \
            (out / "results.parquet").exists():
        raise ConfigError(f"out: {str(out)!r} holds the rows of another function "
                          f"({json.loads(kept.read_text())['solve_one']}, here "
                          f"{record['solve_one']}): use another folder")
    check_writable(out, "out")
    store = ResultStore(out, FLUSH_SECONDS)
    done = store.finished(retry_failed)
    todo = [t for t in tasks if t["key"] not in done]
    atomic_write(out / RECORD, json.dumps(record))
    return solve_and_report(todo, len(tasks), store, out, workers, scheduler, chunk,
                            progress, echo, lambda t: run_one(solve_one, t), run_chunk,
                            solve_one=solve_one)


__all__ = ["grid", "run", "run_one"]
