"""The paper's single swing (Sect. 4.3, variable stiffness, free T) at other bar distances.

The stiffopt problem is :func:`stiffopt.experiments.brachiation.swing_problem` (the same
builder as the paper's experiment; only ``d_start`` / ``d_target`` change, so every task
shares one compiled solver), solved with stiffopt's default options from u = 0 at the
nominal T = 0.8 s; the IPOPT peer is ``benchmarks/casadi_swing.py`` (same model, RK4, N,
cost, bounds and initial guess, T in [0.2, 3.2] s).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

TASKS = ((0.42, 0.36), (0.42, 0.46), (0.42, 0.54), (0.42, 0.62),
         (0.38, 0.46), (0.38, 0.62), (0.46, 0.36), (0.46, 0.54))
"""``(d_start, d_target)`` [m]: 8 tasks, the paper's (0.42, 0.46) among them."""


def task_name(d_start, d_target, N):
    return f"swing_{d_start:.2f}_to_{d_target:.2f}_N{N}"


def stiffopt_problem(d_start, d_target, N):
    from stiffopt.experiments import brachiation as bx
    return bx.swing_problem(d_start=d_start, d_target=d_target, N=N)


def solve_ipopt(d_start, d_target, N, repeats=0) -> dict:
    from casadi_swing import solve
    r = solve(N, d_start=d_start, d_target=d_target, repeats=repeats)
    return {"J": r["J"], "durations": [r["T"]], "status": r["status"],
            "iterations": r["iterations"], "solve_s": r["solve_s"], "first_s": r["first_s"]}


GUESS = np.zeros(2)
