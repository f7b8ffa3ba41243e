"""Infeasible starts on the suite: a straight-line state guess (multiple shooting, FDDP)
against the zero-control start, for the swing-ups.

Each problem of :mod:`suite.problems` with a goal state is solved by stiffopt twice with its
default options: from the suite's control guess alone (its rollout, single shooting) and
from the same controls with ``x_init = stiffopt.straight_line_guess(problem, goal)`` (the
line in time from the initial state to the goal over the nominal horizon). Free-time
problems close the gaps in a fixed-time solve at the nominal durations first, then run
Algorithm 1 (see :mod:`stiffopt.shooting`). Per start: status, iterations (all iLQR
iterations, the gap-closing solve included), J, final time, and the solve time after
compilation (median of ``--repeats``).

    python -m suite.infeasible [--quick] [--repeats 3] [--out DIR]

Writes ``DIR/infeasible.json`` and ``DIR/infeasible.md`` and prints the table.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import stiffopt as so  # noqa: E402
from stiffopt.io import atomic_write, write_json  # noqa: E402

from suite import problems  # noqa: E402

SWING_UPS = ("pendulum", "acrobot", "cartpole_fixed", "cartpole_free")


def cases(quick):
    N = 40 if quick else 100
    make = {"pendulum": lambda: problems.pendulum(N), "acrobot": lambda: problems.acrobot(N),
            "cartpole_fixed": lambda: problems.cartpole(N),
            "cartpole_free": lambda: problems.cartpole(N, free_time=True)}
    return [make[name]() for name in SWING_UPS]


def _solve(prob, guess, free_time, x_init):
    if free_time:
        return so.solve_spatiotemporal(prob, guess, x_init=x_init, progress=False)
    return so.solve(prob, guess, x_init=x_init)


def run_case(sp, repeats):
    prob = sp.stiffopt_problem()
    rows = []
    for start, x_init in (("zero controls", None),
                          ("straight line", so.straight_line_guess(prob, sp.params["goal"]))):
        t0 = time.perf_counter()
        sol = _solve(prob, sp.guess, sp.free_time, x_init)
        first = time.perf_counter() - t0
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sol = _solve(prob, sp.guess, sp.free_time, x_init)
            walls.append(time.perf_counter() - t0)
        wall = float(np.median(walls))
        rows.append({"problem": sp.name, "start": start, "status": sol.status.name,
                     "iterations": int(sol.iterations), "J": float(sol.cost),
                     "T": float(sol.final_time), "solve_s": wall,
                     "compile_s": max(first - wall, 0.0),
                     "gap_iterations": (sol.info.get("feasibility_solve") or {}).get(
                         "iterations")})
    return rows


def table(rows) -> str:
    lines = ["| problem | start | status | iterations | J | T [s] | solve [s] |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['start']} | {r['status']} | {r['iterations']} | "
                     f"{r['J']:.6g} | {r['T']:.4g} | {r['solve_s']:.3g} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 40 instead of 100")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="bench_out")
    a = ap.parse_args(argv)
    rows = [r for sp in cases(a.quick) for r in run_case(sp, a.repeats)]
    out = Path(a.out)
    md = table(rows)
    write_json(out / "infeasible.json", rows)
    atomic_write(out / "infeasible.md", md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
