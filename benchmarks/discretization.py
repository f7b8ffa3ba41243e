"""Discretization study for the single swing: Euler vs RK4 at several N.

For each setting: temporal optimization (as `stiffopt reproduce swing`), then the open-loop
commands replayed on the continuous robot (DOP853, rtol 1e-10). Prints a table and writes
``OUT/discretization.md``; the committed ``docs/discretization.md`` is refreshed only with
``--update-docs``.

    python benchmarks/discretization.py [--out DIR] [--update-docs]
"""
import argparse
from pathlib import Path

import numpy as np

import stiffopt as so
from stiffopt.experiments import brachiation as bx
from stiffopt.experiments import swing
from stiffopt.io import write_outputs
from stiffopt.simulate import replay

SETTINGS = [("euler", 200), ("euler", 400), ("euler", 800), ("rk4", 100), ("rk4", 200),
            ("rk4", 400)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="bench")
    ap.add_argument("--update-docs", action="store_true",
                    help="also refresh the committed docs/discretization.md")
    a = ap.parse_args()
    rows = []
    for integ, N in SETTINGS:
        prob = bx.swing_problem(N=N, integrator=integ)
        sol = so.solve_spatiotemporal(prob, np.zeros(2), temporal=swing.TEMPORAL,
                                      options=bx.SOLVER_OPTIONS)
        rep = replay(prob, sol)
        rows.append((integ, N, sol.final_time, sol.cost, bx.gripper_error(sol.x[0][-1], prob),
                     bx.gripper_error(rep.x[0][-1], prob), rep.cost,
                     100 * (rep.cost - sol.cost) / sol.cost))
        print(rows[-1], flush=True)
    head = ("| integrator | N | T* [s] | J (discrete) | error, discrete [m] | error, replayed [m] | "
            "J replayed | J replayed vs discrete |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r[0]} | {r[1]} | {r[2]:.4f} | {r[3]:.4f} | {r[4]:.4f} | {r[5]:.4f} | {r[6]:.4f} "
              f"| {r[7]:+.2f} % |" for r in rows]
    text = ("# Discretization study: single swing (Sect. 4.3)\n\n"
            "Temporal optimization at each setting, then the open-loop commands replayed on the "
            "continuous-time robot with DOP853 (rtol = atol = 1e-10), zero-order hold. Produced by "
            "`python benchmarks/discretization.py --update-docs`.\n\n" + "\n".join(lines) + "\n")
    print(text)
    for path in write_outputs(text, Path(a.out) / "discretization.md",
                              Path(__file__).resolve().parent.parent / "docs" / "discretization.md",
                              a.update_docs):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
