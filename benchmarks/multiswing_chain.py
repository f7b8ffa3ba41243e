"""The multi-swing's fixed-time solves (paper Sect. 5, nominal times) under several inner
options and initialization chains: status, J and iterations at w_q = 100, 300, 1000
(issue 15: which choices make the inner solves end ``CONVERGED``).

    python benchmarks/multiswing_chain.py [--dt 0.005] [--only NAME ...] [--out FILE]

Candidates (``--only`` picks some):

* ``absolute-400``: the previous version's options (absolute regularization, ``mu_init``
  1e-2, ``reg_alpha`` 0, 400 iterations), the whole chain at ``dt``;
* ``default-1e-7``: the library's scale-free defaults with ``tol`` 1e-7, 1000 iterations,
  the whole chain at ``dt``;
* ``c2f-1e-8`` / ``c2f-1e-7``: the chain at 10 ms, refined to ``dt`` (coarse to fine), with
  ``tol`` 1e-8 / 1e-7 (1500 iterations);
* ``c2f-1e-7-absolute``: as ``c2f-1e-7`` with the absolute regularization;
* ``continuation``: ``SOLVER_OPTIONS`` (= ``c2f-1e-7``), w_q = 100 and 1000 started from the
  w_q = 300 optimum (the experiment's choice).

Also the restart check: the w_q = 300 optimum solved again (regularization back at 0).
Prints one row per candidate and weight, writes JSON (default
``benchmarks/multiswing_chain.json``).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from stiffopt import ILQROptions, solve
from stiffopt.experiments import multiswing as ms
from stiffopt.io import atomic_write

WEIGHTS = (100.0, 300.0, 1000.0)
ABSOLUTE = dict(mu_init=1e-2, mu_min=1e-3, mu_relative=False, reg_alpha=0.0)
CANDIDATES = {
    "absolute-400": (ILQROptions(max_iter=400, **ABSOLUTE), None),
    "default-1e-7": (ILQROptions(max_iter=1000, tol=1e-7), None),
    "c2f-1e-8": (ILQROptions(max_iter=1500), ms.COARSE_DT),
    "c2f-1e-7": (ms.SOLVER_OPTIONS, ms.COARSE_DT),
    "c2f-1e-7-absolute": (ILQROptions(max_iter=1500, tol=1e-7, **ABSOLUTE), ms.COARSE_DT),
}


def row(name, w, sol, prob, seconds, chain=None):
    r = {"candidate": name, "w_q": w, "status": sol.status.name, "J": sol.cost,
         "iterations": sol.iterations, "grasp_errors_m": ms.grasp_errors(sol, prob),
         "seconds": seconds}
    if chain is not None:
        r["swing-up alone"] = chain["swing-up alone"]["status"]
    print(f"{name:18s} w_q {w:6g}  {r['status']:15s} J {r['J']:9.4f}  its {r['iterations']:5d}"
          f"  swing-up alone {r.get('swing-up alone', '-'):15s}  {seconds:6.1f} s", flush=True)
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dt", type=float, default=0.005)
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".json")))
    a = ap.parse_args(argv)
    names = list(CANDIDATES) + ["continuation"] if a.only is None else a.only
    rows = []
    for name in names:
        if name == "continuation":
            mp, _, base = ms.solve_chain(a.dt, ms.W_Q)
            t = time.perf_counter()
            again = solve(mp, [np.asarray(u) for u in base.u], options=ms.SOLVER_OPTIONS)
            rows.append(row("restart of 300", ms.W_Q, again, mp, time.perf_counter() - t))
            for w in (100.0, 1000.0):
                p2 = ms.multiswing_problem(a.dt, w)
                t = time.perf_counter()
                s = solve(p2, [np.asarray(u) for u in base.u], options=ms.SOLVER_OPTIONS)
                rows.append(row(name, w, s, p2, time.perf_counter() - t))
            continue
        options, coarse = CANDIDATES[name]
        for w in WEIGHTS:
            t = time.perf_counter()
            mp, _, s = ms.solve_chain(a.dt, w, options=options, coarse=coarse)
            rows.append(row(name, w, s, mp, time.perf_counter() - t, s.info["chain"]))
    atomic_write(a.out, json.dumps({"dt": a.dt, "rows": rows}, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
