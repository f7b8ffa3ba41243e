"""stiffopt alone over the whole suite (problems beyond the paper and the swing tasks) under
several :class:`stiffopt.ILQROptions` candidates: iterations, J, status, time per problem.

Every option is a traced number, so one compiled solver per problem serves every candidate:
each problem is compiled once (a warm-up solve with the first candidate), then each
candidate is solved and timed once (the candidates' times come from the same process,
side by side). Peers' times are in ``benchmarks/RESULTS.md`` (suite section).

    python benchmarks/regularization.py [--quick] [--fixed] [--only NAME ...]
        [--candidate NAME field=value,field=value ...] [--out FILE]

``--fixed``: the fixed-time solves alone (the inner solver without the outer loop, whose
iteration totals follow its path): every problem at its start durations and, for a
free-time one, also at the durations of its temporal optimum (computed once, with the
first candidate), rows ``NAME@start`` and ``NAME@opt``.

Without ``--candidate`` it runs the defaults only (candidate ``default``). Prints one row per
problem and candidate, then the totals and the worst case per candidate; writes JSON.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import stiffopt as so  # noqa: E402
from stiffopt.io import atomic_write  # noqa: E402
from suite import problems, swing  # noqa: E402


def cases(quick):
    """``(name, problem, guess, free_time)`` of every suite problem and swing task."""
    out = [(sp.name, sp.stiffopt_problem(), sp.guess, sp.free_time)
           for sp in problems.all_problems(small=quick)]
    N = 100 if quick else 400
    for ds, dt in swing.TASKS:
        out.append((swing.task_name(ds, dt, N), swing.stiffopt_problem(ds, dt, N), swing.GUESS,
                    True))
    return out


def parse_candidate(text):
    """``"name field=v,field=v"`` -> ``(name, {field: value})``."""
    name, _, rest = text.partition(" ")
    fields = {}
    for item in filter(None, rest.replace(" ", "").split(",")):
        k, _, v = item.partition("=")
        if k not in so.ILQROptions._fields:
            raise SystemExit(f"--candidate: unknown ILQROptions field {k!r}")
        fields[k] = type(getattr(so.ILQROptions(), k))(float(v)) if v not in ("True", "False") \
            else v == "True"
    return name, fields


def solve(problem, guess, free, options, durations=None):
    t0 = time.perf_counter()
    if durations is not None:
        sol = so.solve(problem, guess, options=options, durations=durations)
    elif free:
        sol = so.solve_spatiotemporal(problem, guess, options=options, progress=False)
    else:
        sol = so.solve(problem, guess, options=options)
    return sol, time.perf_counter() - t0


def expand(items, fixed, only, first):
    """``(name, problem, guess, free, durations)``: the cases selected by ``only``, with
    ``fixed`` each at its start durations and a free-time one also at its optimum's."""
    for name, prob, guess, free in items:
        if only and not any(name.startswith(o) for o in only):
            continue
        if not fixed:
            yield name, prob, guess, free, None
            continue
        yield name + "@start", prob, guess, False, np.asarray(prob.durations)
        if free:
            opt = solve(prob, guess, True, first)[0]
            yield name + "@opt", prob, guess, False, np.asarray(opt.durations)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="CI sizes, swing at N = 100")
    ap.add_argument("--only", nargs="*", default=None, help="problem names (prefixes)")
    ap.add_argument("--candidate", action="append", default=None,
                    help='"NAME field=value,..." (repeatable)')
    ap.add_argument("--fixed", action="store_true",
                    help="fixed-time solves at the start and optimal durations")
    ap.add_argument("--out", default="bench/regularization.json")
    a = ap.parse_args(argv)
    cands = [parse_candidate(c) for c in (a.candidate or ["default"])]
    rows = []
    for name, prob, guess, free, dur in expand(cases(a.quick), a.fixed, a.only,
                                               so.ILQROptions(**cands[0][1])):
        solve(prob, guess, free, so.ILQROptions(**cands[0][1]), dur)      # compile
        for cname, fields in cands:
            sol, wall = solve(prob, guess, free, so.ILQROptions(**fields), dur)
            r = {"problem": name, "candidate": cname, "status": sol.status.name,
                 "iterations": int(sol.iterations), "outer": sol.info.get("outer_iterations"),
                 "J": float(sol.cost), "durations": np.asarray(sol.durations).tolist(),
                 "time_s": wall}
            rows.append(r)
            print(f"{name:28s} {cname:12s} {r['status']:15s} {r['iterations']:6d} "
                  f"{str(r['outer']):>4s} {r['J']:12.6g} "
                  + " ".join(f"{d:.3f}" for d in r["durations"]) + f"  {wall:7.3f} s",
                  flush=True)
    print()
    for cname, _ in cands:
        mine = [r for r in rows if r["candidate"] == cname]
        if not mine:
            continue
        worst = max(mine, key=lambda r: r["iterations"])
        slow = max(mine, key=lambda r: r["time_s"])
        bad = [r["problem"] for r in mine if r["status"] != "CONVERGED"]
        print(f"{cname:12s} total iterations {sum(r['iterations'] for r in mine):6d}, total "
              f"time {sum(r['time_s'] for r in mine):7.2f} s, worst {worst['problem']} "
              f"({worst['iterations']}), slowest {slow['problem']} ({slow['time_s']:.2f} s), "
              f"not CONVERGED: {bad or 'none'}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, json.dumps({"quick": a.quick, "candidates": dict(cands), "rows": rows},
                                 indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
