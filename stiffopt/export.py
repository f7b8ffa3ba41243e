"""Export of open-loop commands (and feedback gains) at a robot's control rate.

The commands of a :class:`~stiffopt.Solution` are piecewise constant on the solver's grid;
:func:`resample` samples them (zero-order hold) at ``rate`` Hz from t = 0 to T_f. The CSV
header states the columns and their units.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .io import atomic_write
from .solution import Solution, step_index


def resample(sol: Solution, rate: float):
    """``(t (S,), phase (S,), u (S, m), gains (S, m, n))`` sampled at ``rate`` Hz (a finite
    rate > 0)."""
    if isinstance(rate, bool) or not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate: expected a finite rate > 0 Hz, received {rate!r}")
    T = sol.final_time
    t = np.arange(0.0, T + 0.5 / rate, 1.0 / rate)
    t = t[t <= T + 1e-12]
    starts = np.concatenate([[0.0], np.cumsum(sol.durations)[:-1]])
    phase = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(sol.u) - 1)
    u, L = [], []
    for ti, j in zip(t, phase):
        # a sample on a grid point takes the new step's control
        k = int(step_index(sol.t[j] - sol.t[j][0], ti - starts[j], rel_eps=1e-9))
        u.append(sol.u[j][k])
        L.append(sol.gains[j][k])
    return t, phase, np.asarray(u), np.asarray(L)


def export_csv(sol: Solution, path, rate: float, gains: bool = False, units=None):
    """Write ``t, phase, u1..um`` (and ``L{i}_{j}`` gains) at ``rate`` Hz to ``path``.

    ``units``: one unit per control for the header (default ``"-"``: not stated; the
    command line gives the brachiator's servo angles ``rad``). The header names the
    solve's status. A ``NON_FINITE`` solution is refused (ValueError): its commands are not
    a movement to send to a robot."""
    from .status import Status
    if sol.status == Status.NON_FINITE:
        raise ValueError(f"sol: a NON_FINITE solution has no commands to export "
                         f"({sol.message})")
    t, phase, u, L = resample(sol, rate)
    m = u.shape[1]
    units = list(units) if units is not None else ["-"] * m
    if len(units) != m:
        raise ValueError(f"units: expected one per control ({m}), received {len(units)}")
    cols = ["t [s]", "phase [-]"] + [f"u{i + 1} [{units[i]}]" for i in range(m)]
    data = [t, phase, *u.T]
    if gains:
        n = L.shape[2]
        for i in range(m):
            for j in range(n):
                cols.append(f"L{i + 1}_{j + 1} [{units[i]}/state unit]")
                data.append(L[:, i, j])
    header = (f"stiffopt open-loop commands at {rate:g} Hz (zero-order hold), T_f = "
              f"{sol.final_time:.6f} s, switching times {np.round(sol.switching_times, 6).tolist()}"
              f" s, solve status {sol.status.name}\n" + ",".join(cols))
    arr = np.column_stack(data)

    def write(fh):
        np.savetxt(fh, arr, delimiter=",", header=header, comments="# ", fmt="%.9g")
    atomic_write(Path(path), write)
    return Path(path)
