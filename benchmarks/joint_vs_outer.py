"""The joint temporal optimization (``TemporalOptions(method="joint")``) against Algorithm 1's
outer loop (the default ``"quasi-newton"``) on every free-time problem of the suite and the
paper's swing at the suite's 8 tasks: status, iterations, J, durations and solve time
(after compilation, median of ``--repeats``), both solved side by side in one run.

    python benchmarks/joint_vs_outer.py [--quick] [--repeats 3] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import stiffopt as so  # noqa: E402
from stiffopt.io import atomic_write  # noqa: E402
from suite import problems, swing  # noqa: E402

METHODS = ("quasi-newton", "joint")


def cases(quick):
    out = [(sp.name, sp.stiffopt_problem(), sp.guess) for sp in problems.all_problems(small=quick)
           if sp.free_time]
    N = 100 if quick else 400
    for ds, dt in (swing.TASKS[:2] if quick else swing.TASKS):
        out.append((swing.task_name(ds, dt, N), swing.stiffopt_problem(ds, dt, N), swing.GUESS))
    return out


def run(problem, guess, method, repeats):
    t = so.TemporalOptions(method=method)
    t0 = time.perf_counter()
    sol = so.solve_spatiotemporal(problem, guess, temporal=t, progress=False)
    first = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = so.solve_spatiotemporal(problem, guess, temporal=t, progress=False)
        walls.append(time.perf_counter() - t0)
    return {"method": method, "status": sol.status.name, "iterations": int(sol.iterations),
            "J": float(sol.cost), "durations": np.asarray(sol.durations).tolist(),
            "solve_s": float(np.median(walls)), "first_call_s": first}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the suite's small sizes")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=None, help="problem names")
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    a = ap.parse_args(argv)
    rows = []
    print(f"{'problem':<26} {'method':<13} {'status':<15} {'iter':>5} {'J':>12} "
          f"{'durations [s]':<24} {'time [s]':>8} {'outer/joint':>11}")
    for name, prob, guess in cases(a.quick):
        if a.only and name not in a.only:
            continue
        pair = [run(prob, guess, m, a.repeats) for m in METHODS]
        ratio = pair[0]["solve_s"] / pair[1]["solve_s"]
        for r in pair:
            r.update(problem=name, time_ratio_outer_over_joint=ratio)
            rows.append(r)
            print(f"{name:<26} {r['method']:<13} {r['status']:<15} {r['iterations']:5d} "
                  f"{r['J']:12.7g} {' '.join(f'{d:.4f}' for d in r['durations']):<24} "
                  f"{r['solve_s']:8.3f} {ratio:11.2f}", flush=True)
    if a.out:
        atomic_write(a.out, json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
