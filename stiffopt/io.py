"""Saving and loading results: ``results.json`` (scalars) and ``solution.npz`` (arrays).

Every write is atomic: the file is written to a temporary name in the same directory and
then renamed, so an interrupted run never leaves a half-written result.
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np

from .checks import is_integer
from .errors import InputError
from .hybrid import uniform_grids
from .status import MESSAGES, Status
from .solution import Solution


@contextlib.contextmanager
def atomic_path(path):
    """Context manager yielding a temporary file name next to ``path``; on a clean exit
    the file is renamed to ``path`` (atomic on POSIX), on an exception it is removed.

    For writers that need a file name (``savefig``, animation writers)::

        with atomic_path("fig.png") as tmp:
            fig.savefig(tmp, format="png")
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp creates the file 0600; give it the mode an ordinary open() would (umask)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path, data):
    """Write ``data`` to ``path`` atomically: a temporary file in the same directory,
    then a rename, so that an interrupted run never leaves a half-written file.

    Args:
        path: the file to write (its folder is created).
        data: ``str`` (written as UTF-8), ``bytes``, or a callable ``write(fh)`` given the
            open binary file.

    Returns:
        The path written.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data.encode() if isinstance(data, str) else data)
    return path


def write_outputs(text: str, out_path, committed_path=None, update: bool = False):
    """Write a generated document to ``out_path``; also refresh its committed copy
    ``committed_path`` (e.g. ``benchmarks/RESULTS.md``) only when ``update`` is set.

    Returns:
        The list of paths written.
    """
    paths = [atomic_write(out_path, text)]
    if update and committed_path is not None:
        paths.append(atomic_write(committed_path, text))
    return paths


def check_writable(directory, what: str = "--out"):
    """Create ``directory`` if needed and check that a file can be written in it, before
    any long computation.

    Raises:
        InputError: naming ``what``, the folder and the reason.
    """
    d = Path(directory)
    try:
        if d.exists() and not d.is_dir():
            raise InputError(f"{what}: {str(d)!r} is not allowed: it exists and is not a folder")
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".stiffopt-write-test.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise InputError(f"{what}: cannot write to folder {str(d)!r}: "
                         f"{exc.strerror or exc}") from None
    return d


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if np.isfinite(f) else str(f)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if hasattr(v, "_asdict"):
        return _jsonable(v._asdict())
    if hasattr(v, "shape") and hasattr(v, "dtype"):
        return _jsonable(np.asarray(v))
    return v


def versions() -> dict:
    import jax
    import scipy

    from . import __version__
    return {"stiffopt": __version__, "jax": jax.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__, "python": platform.python_version(),
            "machine": platform.machine(), "processor": platform.processor() or platform.machine()}


def write_json(path, obj):
    """Atomically write ``obj`` as JSON (NumPy types converted)."""
    atomic_write(path, json.dumps(_jsonable(obj), indent=2))


def save_solution(directory, sol: Solution, name: str = "solution", extra: dict = None):
    """Write ``DIR/{name}.npz`` (trajectories, controls, gains, time grids) and
    ``DIR/{name}.json`` (costs, times, status, settings, parameters, versions).

    Raises:
        ValueError: ``sol`` not a :class:`~stiffopt.Solution` or ``directory`` not a path
            (the arguments swapped gave pathlib's TypeError about a Solution), or ``name``
            not a plain file name (``""`` wrote hidden ``.npz`` / ``.json`` files, ``"a/b"``
            a subfolder).
        InputError: ``directory`` cannot be written (a file, a path under a file, no
            permission), naming it and why."""
    if not isinstance(sol, Solution):
        raise ValueError(f"sol: expected a stiffopt.Solution, received {type(sol).__name__} "
                         f"(the call is save_solution(directory, sol))")
    if not isinstance(directory, (str, os.PathLike)):
        raise ValueError(f"directory: expected a path, received {type(directory).__name__} "
                         f"(the call is save_solution(directory, sol))")
    if not isinstance(name, str) or not name or name != Path(name).name or name in (".", "..") \
            or name.startswith("."):
        raise ValueError(f"name: expected a plain file name (no folder, not hidden), "
                         f"received {name!r}")
    directory = check_writable(directory, "directory")
    arrays = {"durations": sol.durations}
    for j in range(len(sol.x)):
        arrays[f"x_{j}"] = sol.x[j]
        arrays[f"u_{j}"] = sol.u[j]
        arrays[f"gains_{j}"] = sol.gains[j]
        arrays[f"t_{j}"] = sol.t[j]
    if sol.beta is not None:
        arrays["beta"] = sol.beta
    if sol.bounds is not None:
        arrays["u_min"], arrays["u_max"] = sol.bounds

    def write(fh):
        np.savez(fh, **arrays)
    atomic_write(directory / f"{name}.npz", write)
    meta = {"cost": sol.cost, "cost_terms": sol.cost_terms, "durations": sol.durations,
            "switching_times": sol.switching_times, "final_time": sol.final_time,
            "status": sol.status.name, "message": sol.message, "iterations": sol.iterations,
            "num_phases": len(sol.x), "beta": sol.beta, "params": sol.params,
            "info": sol.info, "history": sol.history, "versions": versions(),
            **(extra or {})}
    write_json(directory / f"{name}.json", meta)


def load(directory, name: str = "solution") -> Solution:
    """Load a :class:`~stiffopt.Solution` saved by :func:`save_solution`.

    Raises:
        InputError: when ``DIR/{name}.npz`` or ``DIR/{name}.json`` is missing, unreadable
            or inconsistent (the message names the file and what is wrong).
    """
    directory = Path(directory)
    npz, js = directory / f"{name}.npz", directory / f"{name}.json"
    for f in (npz, js):
        if not f.exists():
            raise InputError(f"{f}: no saved solution here (expected {name}.npz and "
                             f"{name}.json written by a stiffopt run)")
    try:
        meta = json.loads(js.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{js}: not a readable solution file: {_reason(exc)}") from None
    if not isinstance(meta, dict):
        raise InputError(f"{js}: not a solution file: expected a JSON object, received "
                         f"{type(meta).__name__}")
    try:
        P, status = meta["num_phases"], Status[meta["status"]]
        cost, iterations = float(meta["cost"]), meta["iterations"]
        for k, v, lo in (("num_phases", P, 1), ("iterations", iterations, 0)):
            if not is_integer(v, lo):
                raise ValueError(f"{k} = {v!r}, expected an integer >= {lo}")
        P, iterations = int(P), int(iterations)
    except KeyError as exc:
        raise InputError(f"{js}: not a solution file: missing or unknown entry {exc}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"{js}: not a solution file: {_reason(exc)}") from None
    try:
        with np.load(npz, allow_pickle=False) as z:
            x = tuple(z[f"x_{j}"] for j in range(P))
            u = tuple(z[f"u_{j}"] for j in range(P))
            gains = tuple(z[f"gains_{j}"] for j in range(P))
            t = tuple(z[f"t_{j}"] for j in range(P))
            durations = z["durations"]
            beta = z["beta"] if "beta" in z else None
            bounds = (z["u_min"], z["u_max"]) if "u_min" in z and "u_max" in z else None
    except KeyError as exc:
        raise InputError(f"{npz}: does not match {js} ({P} phases): missing "
                         f"{_reason(exc)}") from None
    except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError, EOFError, ...
        raise InputError(f"{npz}: not a readable solution archive: {_reason(exc)}") from None
    for j in range(P):
        N = len(u[j])
        if (x[j].ndim != 2 or u[j].ndim != 2 or x[j].shape[0] != N + 1 or t[j].shape != (N + 1,)
                or gains[j].shape != (N, u[j].shape[1], x[j].shape[1])):
            raise InputError(f"{npz}: phase {j}: inconsistent shapes x {x[j].shape}, "
                             f"u {u[j].shape}, gains {gains[j].shape}, t {t[j].shape}")
    if durations.shape != (P,):
        raise InputError(f"{npz}: durations of shape {durations.shape}, expected ({P},)")
    m = u[0].shape[1]
    if bounds is not None and (bounds[0].shape != (m,) or bounds[1].shape != (m,)):
        raise InputError(f"{npz}: control bounds of shapes {bounds[0].shape} / "
                         f"{bounds[1].shape}, expected ({m},) each")
    _check_contents(npz, js, meta, status, cost, x, u, gains, t, durations, beta, bounds)
    message = meta.get("message")
    return Solution(x=x, u=u, gains=gains, t=t, durations=durations, cost=cost,
                    cost_terms=_nonfinite_back(meta.get("cost_terms")), status=status,
                    message=message if isinstance(message, str) else MESSAGES[status],
                    iterations=iterations, history=_nonfinite_back(meta.get("history", [])),
                    beta=beta, params=_params_from_json(meta.get("params")),
                    info=_nonfinite_back(meta.get("info", {})), bounds=bounds)


def _check_contents(npz, js, meta, status, cost, x, u, gains, t, durations, beta, bounds):
    """What :func:`load` refuses beyond the shapes of each phase (session 37's hostile
    tester loaded every one of these as it was, and ``replay`` / ``stiffopt simulate`` then
    ran them: a time grid x10 gave cost 65.8 for 7.17 with ``failed = False``): arrays that
    are not real numbers; phases of other state or control sizes; durations not finite and
    > 0, or other than the JSON's; a time grid other than the one the durations give (each
    phase's uniform grid from its start, :func:`~stiffopt.hybrid.time_grids`); a ``beta`` of
    another shape; bounds with ``u_min > u_max`` or NaN; and non-finite states, controls,
    gains or cost under a ``CONVERGED`` status (a failed solve may hold NaN: its status
    says so)."""
    arrays = {"durations": durations, "beta": beta,
              "u_min": None if bounds is None else bounds[0],
              "u_max": None if bounds is None else bounds[1]}
    for j in range(len(x)):
        arrays.update({f"x_{j}": x[j], f"u_{j}": u[j], f"gains_{j}": gains[j], f"t_{j}": t[j]})
    for k, a in arrays.items():
        if a is not None and not (np.issubdtype(a.dtype, np.floating)
                                  or np.issubdtype(a.dtype, np.integer)):
            raise InputError(f"{npz}: {k} holds {a.dtype} values, expected real numbers")
    n, m = x[0].shape[1], u[0].shape[1]
    for j in range(1, len(x)):
        if x[j].shape[1] != n or u[j].shape[1] != m:
            raise InputError(f"{npz}: phase {j} has {x[j].shape[1]} states and {u[j].shape[1]} "
                             f"controls, phase 0 {n} and {m}")
    d = np.asarray(durations, dtype=float)
    if not (np.all(np.isfinite(d)) and np.all(d > 0)):
        raise InputError(f"{npz}: durations {d.tolist()}: expected finite values > 0")
    saved = meta.get("durations")
    try:
        same = saved is None or np.allclose(np.asarray(saved, dtype=float), d, rtol=1e-12,
                                            atol=0.0)
    except (TypeError, ValueError):
        same = False
    if not same:
        raise InputError(f"{js} and {npz} disagree: durations {saved} and {d.tolist()}")
    scale = max(1.0, float(np.sum(d)))
    grids = uniform_grids(d, [len(tj) - 1 for tj in t])
    for j, (tj, grid, dj) in enumerate(zip(t, grids, d)):
        if not np.allclose(np.asarray(tj, dtype=float), grid, rtol=0.0, atol=1e-9 * scale):
            raise InputError(f"{npz}: t_{j} is not the time grid of the durations (phase {j} "
                             f"from {grid[0]:.9g} s for {dj:.9g} s in {len(tj) - 1} steps; "
                             f"saved from {float(tj[0]):.9g} to {float(tj[-1]):.9g} s)")
    if beta is not None and np.shape(beta) != d.shape:
        raise InputError(f"{npz}: beta of shape {np.shape(beta)}, expected {d.shape}")
    if bounds is not None and (np.any(np.isnan(bounds[0])) or np.any(np.isnan(bounds[1]))
                               or np.any(bounds[0] > bounds[1])):
        raise InputError(f"{npz}: control bounds u_min {bounds[0].tolist()}, u_max "
                         f"{bounds[1].tolist()}: expected u_min <= u_max, no NaN")
    if status == Status.CONVERGED:
        bad = [f"{k}_{j}" for k, arrs in (("x", x), ("u", u), ("gains", gains))
               for j, a in enumerate(arrs) if not np.all(np.isfinite(a))]
        if bad or not np.isfinite(cost):
            raise InputError(f"{js}: status CONVERGED with non-finite "
                             f"{', '.join(bad) if bad else 'cost'} ({npz})")


_NONFINITE = {"inf": float("inf"), "-inf": float("-inf"), "nan": float("nan")}


def _nonfinite_back(v):
    """The non-finite floats that :func:`_jsonable` wrote as the strings ``"inf"``,
    ``"-inf"``, ``"nan"`` (JSON has no such numbers) made floats again, in nested dicts and
    lists (a loaded failed solve's cost terms are numbers, as the saved ones were)."""
    if isinstance(v, dict):
        return {k: _nonfinite_back(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_nonfinite_back(x) for x in v]
    if isinstance(v, str) and v in _NONFINITE:
        return _NONFINITE[v]
    return v


def _reason(exc) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 160 else text[:157] + "..."


def _params_from_json(p):
    if isinstance(p, dict):
        return {k: _params_from_json(v) for k, v in p.items()}
    if isinstance(p, list):
        return np.asarray(p, dtype=float)
    return p
