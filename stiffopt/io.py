"""Saving and loading results: ``results.json`` (scalars) and ``solution.npz`` (arrays).

Every write is atomic: the file is written to a temporary name in the same directory and
then renamed, so an interrupted run never leaves a half-written result.
"""
from __future__ import annotations

import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np

from .status import MESSAGES, Status
from .solution import Solution


def _atomic_write(path: Path, write):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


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
    text = json.dumps(_jsonable(obj), indent=2)
    _atomic_write(Path(path), lambda fh: fh.write(text.encode()))


def save_solution(directory, sol: Solution, name: str = "solution", extra: dict = None):
    """Write ``DIR/{name}.npz`` (trajectories, controls, gains, time grids) and
    ``DIR/{name}.json`` (costs, times, status, settings, parameters, versions)."""
    directory = Path(directory)
    arrays = {"durations": sol.durations}
    for j in range(len(sol.x)):
        arrays[f"x_{j}"] = sol.x[j]
        arrays[f"u_{j}"] = sol.u[j]
        arrays[f"gains_{j}"] = sol.gains[j]
        arrays[f"t_{j}"] = sol.t[j]
    if sol.beta is not None:
        arrays["beta"] = sol.beta

    def write(fh):
        np.savez(fh, **arrays)
    _atomic_write(directory / f"{name}.npz", write)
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
        FileNotFoundError: when ``DIR/{name}.npz`` or ``DIR/{name}.json`` is missing.
    """
    directory = Path(directory)
    npz, js = directory / f"{name}.npz", directory / f"{name}.json"
    for f in (npz, js):
        if not f.exists():
            raise FileNotFoundError(f"{f}: no saved solution here (expected {name}.npz and "
                                    f"{name}.json written by a stiffopt run)")
    meta = json.loads(js.read_text())
    with np.load(npz) as z:
        P = int(meta["num_phases"])
        x = tuple(z[f"x_{j}"] for j in range(P))
        u = tuple(z[f"u_{j}"] for j in range(P))
        gains = tuple(z[f"gains_{j}"] for j in range(P))
        t = tuple(z[f"t_{j}"] for j in range(P))
        durations = z["durations"]
        beta = z["beta"] if "beta" in z else None
    status = Status[meta["status"]]
    return Solution(x=x, u=u, gains=gains, t=t, durations=durations, cost=float(meta["cost"]),
                    cost_terms=meta["cost_terms"], status=status, message=MESSAGES[status],
                    iterations=int(meta["iterations"]), history=meta.get("history", []),
                    beta=beta, params=_params_from_json(meta.get("params")),
                    info=meta.get("info", {}))


def _params_from_json(p):
    if isinstance(p, dict):
        return {k: _params_from_json(v) for k, v in p.items()}
    if isinstance(p, list):
        return np.asarray(p, dtype=float)
    return p
