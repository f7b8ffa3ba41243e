"""Design studies: many independent solves of one task family, on Dask (``stiffopt sweep``).

``TASKS.toml`` is a task file of ``stiffopt solve --config`` (the ``[task]``, ``[robot]``,
``[actuator]``, ``[cost]``, ``[temporal]``, ``[solver]`` tables of :mod:`stiffopt.config`)
plus a ``[sweep]`` table. Each ``[sweep]`` key names a parameter of those tables, by its
name where that is unique (``kappa``, ``d_target``, ``QT``) or as ``section.key``
(``temporal.tol``), and gives its values: a list (``d_target = [0.40, 0.45]``), a range
``{start, stop, num}`` (``numpy.linspace``, both ends included) or, for the nominal
duration, the starts of a multi-start (``T = [0.7, 0.8, 0.9]``: with ``temporal.optimize``
each start is optimized). ``mode = "grid"`` (default) takes every combination, the first
key varying slowest; ``mode = "zip"`` takes the i-th value of every key (equal lengths).
Every task is validated (:func:`stiffopt.config.validate`) before anything runs; a bad key
or value raises :class:`~stiffopt.config.ConfigError` naming it.

Example::

    [task]
    N = 100
    [sweep]
    kappa = {start = 500, stop = 1000, num = 6}
    d_target = [0.40, 0.45, 0.50]

Results: one row per task in ``DIR/results.parquet`` and ``DIR/results.csv`` (columns in
:mod:`stiffopt.sweep_tasks`; lists as JSON text in the CSV), rewritten atomically (a
temporary file renamed over the old one) as rows arrive, at most every
:data:`FLUSH_SECONDS` and at the end, so an interrupted sweep keeps its finished rows.
A task is keyed by a hash of its whole validated configuration; a re-run with the same
``--out`` skips the keys already there (``retry_failed`` re-runs the ``ERROR`` rows).

Execution: ``workers = 0`` solves in this process; otherwise the tasks, ordered by problem
structure (:data:`STRUCTURE_KEYS`, so a chunk shares one compiled solver), go in chunks to
a Dask cluster: a ``LocalCluster`` of ``workers`` processes with one thread each (default:
one per core), started and stopped here, or the cluster at ``scheduler``. The workers must
import the same stiffopt (installed, or on ``PYTHONPATH``).
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from . import sweep_tasks
from .config import SCHEMA, ConfigError, read_toml, refuse, validate
from .io import atomic_write, check_writable

MODES = ("grid", "zip")
RANGE_KEYS = ("start", "stop", "num")
STRUCTURE_KEYS = (("task", "kind"), ("task", "N"), ("task", "integrator"),
                  ("task", "fixed_stiffness"), ("temporal", "optimize"), ("temporal", "method"))
"""Configuration entries that change the compiled problem (the rest are traced numbers)."""
FLUSH_SECONDS = 2.0


# ---------------------------------------------------------------------- the sweep table
def _owners() -> dict:
    own = {}
    for sec, keys in SCHEMA.items():
        for k in keys:
            own.setdefault(k, []).append(sec)
    return own


def _resolve(name: str) -> tuple:
    """``(section, key)`` of a sweep key (``kappa`` or ``actuator.kappa``)."""
    if "." in name:
        sec, k = name.split(".", 1)
        if sec in SCHEMA and k in SCHEMA[sec]:
            return sec, k
    else:
        own = _owners().get(name, [])
        if len(own) == 1:
            return own[0], name
        if len(own) > 1:
            raise ConfigError(f"sweep.{name}: ambiguous key: write one of "
                              f"{', '.join(f'{s}.{name}' for s in own)}")
    allowed = sorted(k for k, s in _owners().items() if len(s) == 1)
    raise ConfigError(f"sweep.{name}: unknown key; sweepable: {', '.join(allowed)} "
                      f"(or section.key)")


def _flatten(table: dict, prefix: str = "") -> list:
    """``[(column, values)]`` of a ``[sweep]`` table (dotted TOML keys arrive nested)."""
    out = []
    for k, v in table.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and not prefix and k in SCHEMA:   # [sweep] actuator.kappa = ...
            out.extend(_flatten(v, f"{k}."))
        else:
            out.append((name, v))
    return out


def _range(name: str, rule, r: dict) -> list:
    missing = [k for k in RANGE_KEYS if k not in r]
    if missing:
        raise ConfigError(f"sweep.{name}: value {r!r} is not allowed: a range needs "
                          f"start, stop and num (missing {', '.join(missing)})")
    if rule[0] not in ("float", "int"):
        raise ConfigError(f"sweep.{name}: value {r!r} is not allowed: a range needs a numeric "
                          f"key; give a list of values")
    for k in ("start", "stop"):
        v = r[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise refuse(f"sweep.{name}.{k}", v, "a finite number")
    num = r["num"]
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise refuse(f"sweep.{name}.num", num, "an integer >= 1")
    # to 15 significant digits: the points as written (0.44, not linspace's
    # 0.44000000000000006, which the table showed and the task key hashed)
    vals = [float(f"{v:.15g}") for v in np.linspace(float(r["start"]), float(r["stop"]), num)]
    if rule[0] == "int":
        if any(abs(v - round(v)) > 1e-9 for v in vals):
            raise ConfigError(f"sweep.{name}: value {r!r} is not allowed: the range of an "
                              f"integer key must give integers, got {vals}")
        vals = [int(round(v)) for v in vals]
    return vals


def parse_sweep(table) -> tuple:
    """``(mode, [(column, section, key, values)])`` of a ``[sweep]`` table."""
    if not isinstance(table, dict):
        raise refuse("sweep", table, "a table")
    table = dict(table)
    mode = table.pop("mode", "grid")
    if mode not in MODES:
        raise refuse("sweep.mode", mode, f"one of {list(MODES)}")
    axes = []
    for name, v in _flatten(table):
        sec, k = _resolve(name)
        if isinstance(v, dict):
            vals = _range(name, SCHEMA[sec][k], v)
        elif isinstance(v, list):
            vals = v
        else:
            raise refuse(f"sweep.{name}", v, "a list of values or a range {start, stop, num}")
        if not vals:
            raise refuse(f"sweep.{name}", [], "at least one value")
        clash = next((a[0] for a in axes if (a[1], a[2]) == (sec, k)), None)
        if clash is not None:
            raise ConfigError(f"sweep.{name}: not allowed beside sweep.{clash}: both name "
                              f"{sec}.{k}; give its values once")
        axes.append((name, sec, k, vals))
    if mode == "zip" and len({len(a[3]) for a in axes}) > 1:
        raise ConfigError("sweep.mode: value 'zip' is not allowed: the lists have different "
                          "lengths (" + ", ".join(f"{a[0]}: {len(a[3])}" for a in axes) + ")")
    return mode, axes


def combinations(mode: str, axes: list) -> list:
    """The value tuples of the sweep: the grid (first axis slowest) or the zip."""
    lists = [a[3] for a in axes]
    if mode == "zip":
        return list(zip(*lists))
    return list(itertools.product(*lists))


def task_key(cfg: dict) -> str:
    """Hash of a validated configuration (16 hex digits): the task's identity on resume."""
    text = json.dumps(cfg, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def expand(spec: dict) -> list:
    """The tasks of a parsed ``TASKS.toml`` dict (base tables + ``[sweep]``), each
    ``{"task", "key", "inputs", "config"}``; every configuration validated.

    Raises:
        ConfigError: an unknown key, a bad value (naming the task) or repeated tasks.
    """
    if not isinstance(spec, dict) or "sweep" not in spec:
        raise ConfigError("sweep: the tasks file needs a [sweep] table of parameters and "
                          "their values")
    base = {k: v for k, v in spec.items() if k != "sweep"}
    validate(base)
    mode, axes = parse_sweep(spec["sweep"])
    tasks, seen = [], {}
    combos = combinations(mode, axes)
    for i, values in enumerate(combos):
        raw = copy.deepcopy(base)
        for (name, sec, k, _), v in zip(axes, values):
            raw.setdefault(sec, {})[k] = v
        try:
            cfg = validate(raw)
        except ConfigError as exc:
            raise ConfigError(f"sweep: {exc} (task {i + 1} of {len(combos)})") from None
        key = task_key(cfg)
        if key in seen:
            raise ConfigError(f"sweep: task {i + 1} repeats task {seen[key] + 1} (same inputs)")
        seen[key] = i
        inputs = {name: cfg[sec][k] for name, sec, k, _ in axes}
        tasks.append({"task": i, "key": key, "inputs": inputs, "config": cfg})
    return tasks


def load_tasks(path) -> list:
    """Read, expand and validate ``TASKS.toml`` (:func:`expand`)."""
    return expand(read_toml(path, "sweep"))


def structure(cfg: dict) -> tuple:
    return tuple(str(cfg.get(sec, {}).get(k, "")) for sec, k in STRUCTURE_KEYS)


def chunks(tasks: list, size: int) -> list:
    """Tasks ordered by structure, cut into chunks of ``size`` that share one structure."""
    out = []
    by = sorted(tasks, key=lambda t: (structure(t["config"]), t["task"]))
    for _, group in itertools.groupby(by, key=lambda t: structure(t["config"])):
        group = list(group)
        out.extend(group[i:i + size] for i in range(0, len(group), size))
    return out


# ---------------------------------------------------------------------- running
def check_run_args(workers, scheduler, chunk):
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers and --scheduler: give one of them, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 0):
        raise refuse("--workers", workers, "an integer >= 0 (0: in this process)")
    if scheduler is not None and "://" not in str(scheduler):
        raise refuse("--scheduler", scheduler, "a Dask scheduler address such as "
                     "tcp://host:8786")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise refuse("--chunk", chunk, "an integer >= 1")


def default_workers() -> int:
    """One worker per core available to this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _error_rows(chunk, exc) -> list:
    msg = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    return [{"task": t["task"], "key": t["key"], **t["inputs"], "status": sweep_tasks.ERROR,
             "error": msg, "worker": "?"} for t in chunk]


def _client(workers, scheduler):
    try:
        from dask.distributed import Client
    except ImportError:
        raise ConfigError("--workers/--scheduler: Dask is not installed: pip install "
                          "'stiffopt[dask]' (or --workers 0 to solve in this process)") from None
    if scheduler is not None:
        return _remote_client(Client, scheduler), None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


CONNECT_SECONDS = 30.0
"""How long ``--scheduler`` waits to connect and for a first worker before it gives up
(exit 2). Dask's own ``timeout`` does not bound every case: at a port that accepts the
connection but is no Dask scheduler (an HTTP server, e.g. the dashboard's 8787 for the
scheduler's 8786) ``Client`` waited forever, and a scheduler without workers leaves the
sweep at 0 tasks forever."""


def _remote_client(Client, scheduler):
    """A ``Client`` of the scheduler at ``scheduler`` with at least one worker, or a
    ConfigError within :data:`CONNECT_SECONDS` (connected in a daemon thread, so that a
    connection that never answers cannot hold the process)."""
    import threading

    box = {}

    def connect():
        try:
            box["client"] = Client(scheduler, timeout=f"{CONNECT_SECONDS:g}s")
        except BaseException as exc:  # noqa: BLE001  (reported below, as a bad address)
            box["error"] = exc
    th = threading.Thread(target=connect, daemon=True)
    th.start()
    th.join(CONNECT_SECONDS + 5.0)
    if "client" not in box:
        why = (f"{type(box['error']).__name__}: {box['error']}" if "error" in box else
               f"no answer in {CONNECT_SECONDS:g} s")
        raise ConfigError(f"--scheduler: cannot connect to a Dask scheduler at "
                          f"{scheduler!r} ({' '.join(why.split())[:200]}); expected the "
                          f"scheduler's address (tcp://HOST:8786 by default, not the "
                          f"dashboard's port)")
    client = box["client"]
    try:
        client.wait_for_workers(1, timeout=CONNECT_SECONDS)
    except Exception:  # noqa: BLE001  (dask raises TimeoutError or its own)
        client.close()
        raise ConfigError(f"--scheduler: the Dask scheduler at {scheduler!r} has no workers "
                          f"after {CONNECT_SECONDS:g} s (start some: dask worker "
                          f"{scheduler})") from None
    return client


def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` single-thread worker processes (its dashboard
    on a free port of this machine only)."""
    import logging

    import signal

    from dask.distributed import LocalCluster
    # the worker processes are started with Ctrl-C ignored (they inherit it): Ctrl-C at the
    # terminal reaches the whole process group, and each worker then printed tracebacks of
    # its interrupted task and cancelled RPCs; the sweep process alone handles it, keeps the
    # finished rows and closes the cluster
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    finally:
        signal.signal(signal.SIGINT, before)


def _run_dask(todo, store, bar, workers, scheduler, chunk, run_chunk, **kwargs):
    """Solve ``todo`` on Dask, ``run_chunk(chunk, **kwargs) -> rows`` per chunk, the rows
    into ``store`` as they come (a chunk that raises, e.g. its worker died, is rows
    ``ERROR``)."""
    from dask.distributed import as_completed
    client, cluster = _client(workers, scheduler)
    futures = []
    try:
        n = len(client.scheduler_info()["workers"]) or 1
        size = chunk or max(1, min(16, math.ceil(len(todo) / (4 * n))))
        parts = chunks(todo, size)
        futures = client.map(run_chunk, parts, pure=False, **kwargs)
        part_of = {f.key: p for f, p in zip(futures, parts)}
        for f in as_completed(futures):
            try:
                rows = f.result()
            except Exception as exc:  # noqa: BLE001 - e.g. a worker died: rows say so
                rows = _error_rows(part_of[f.key], exc)
            store.add(rows)
            bar(rows)
    finally:
        if futures:
            client.cancel(futures)
        client.close()
        if cluster is not None:
            cluster.close()


def run(tasks_path, out, *, workers=None, scheduler=None, chunk=None, replay=False,
        retry_failed=False, progress=True, echo=print) -> dict:
    """Run (or resume) a sweep: every task of ``tasks_path`` without a row in ``out``.

    Args:
        tasks_path: ``TASKS.toml`` (module doc).
        out: result directory (``results.parquet``, ``results.csv``, ``tasks.toml``).
        workers: ``0`` in this process; ``N`` a LocalCluster of ``N`` single-thread worker
            processes; ``None`` one per core (unless ``scheduler``).
        scheduler: address of an existing Dask scheduler (``tcp://host:8786``).
        chunk: tasks per Dask task (default: about four chunks per worker, at most 16).
        replay: also replay each solution on the continuous model (``replay_error_m``).
        retry_failed: solve the tasks whose row is an ``ERROR`` again.
        progress: show a tqdm bar (done, failed, rate).
        echo: where the closing line goes.

    Returns:
        ``{"tasks", "skipped", "solved", "converged", "failed", "statuses", "seconds",
        "out"}`` of this run: ``solved`` the tasks that returned a solution (whatever its
        status), ``converged`` those of them that ended ``CONVERGED``, ``failed`` those
        that raised (rows with status ``ERROR``), ``statuses`` the count of each status.

    Raises:
        ConfigError: bad tasks file or arguments (before anything runs).
        KeyboardInterrupt: after writing the rows finished so far.
    """
    from .sweep_results import ResultStore
    check_run_args(workers, scheduler, chunk)
    tasks = load_tasks(tasks_path)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out: {str(out)!r} is not a directory")
    kept = out / "tasks.toml"
    if kept.is_file() and kept.read_text() != Path(tasks_path).read_text() and \
            (out / "results.parquet").exists():
        raise ConfigError(f"--out: {str(out)!r} holds the results of another tasks file "
                          f"({kept}); its rows would mix with this one's under the same "
                          f"task numbers: use another --out (or the same tasks file to "
                          f"resume)")
    check_writable(out, "--out")   # before any solve: a folder that cannot be made is input
    store = ResultStore(out, FLUSH_SECONDS)
    done = store.finished(retry_failed)
    todo = [t for t in tasks if t["key"] not in done]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "tasks.toml", Path(tasks_path).read_text())
    return solve_and_report(todo, len(tasks), store, out, workers, scheduler, chunk, progress,
                            echo, lambda t: sweep_tasks.run_task(t, replay),
                            sweep_tasks.run_chunk, replay=replay)


def solve_and_report(todo, num_tasks, store, out, workers, scheduler, chunk, progress, echo,
                     run_one, run_chunk, **chunk_kwargs) -> dict:
    """Solve the tasks ``todo`` into ``store`` (``run_one(task) -> row`` in this process
    where ``workers == 0``, else ``run_chunk(chunk, **chunk_kwargs) -> rows`` on Dask), with
    a progress bar, the table flushed at the end (also on Ctrl-C); the summary of
    :func:`run` (of :func:`stiffopt.sweep_map.run` likewise) and its closing line."""
    from tqdm.auto import tqdm
    statuses = {}       # rows of this run per status (ERROR: the task raised)
    pbar = tqdm(total=len(todo), unit="task", desc="sweep", disable=not progress or not todo)

    def bar(rows):
        for r in rows:
            statuses[str(r.get("status"))] = statuses.get(str(r.get("status")), 0) + 1
        pbar.update(len(rows))
        pbar.set_postfix(failed=statuses.get(sweep_tasks.ERROR, 0), refresh=False)

    t0 = time.perf_counter()
    try:
        if todo and workers == 0:
            for t in todo:
                rows = [run_one(t)]
                store.add(rows)
                bar(rows)
        elif todo:
            n = default_workers() if workers is None and scheduler is None else workers
            _run_dask(todo, store, bar, n, scheduler, chunk, run_chunk, **chunk_kwargs)
    finally:
        pbar.close()
        store.flush()
    seconds = time.perf_counter() - t0
    n, failed = sum(statuses.values()), statuses.get(sweep_tasks.ERROR, 0)
    converged = statuses.get("CONVERGED", 0)
    res = {"tasks": num_tasks, "skipped": num_tasks - len(todo), "solved": n - failed,
           "converged": converged, "failed": failed, "statuses": dict(sorted(statuses.items())),
           "seconds": seconds, "out": str(out)}
    other = {k: v for k, v in res["statuses"].items() if k not in ("CONVERGED", sweep_tasks.ERROR)}
    echo(f"{res['solved']} solved ({converged} CONVERGED"
         + "".join(f", {v} {k}" for k, v in other.items())
         + f"), {failed} failed (ERROR), {res['skipped']} already in {out}"
         + (f"; {n / seconds:.3g} tasks/s" if n else "")
         + f"; results in {out / 'results.parquet'} and results.csv")
    return res
