"""stiffopt benchmarks: time per iLQR iteration against N, and the no-recompile check.

Prints a table and writes ``OUT/bench.json`` and ``benchmarks/RESULTS.md``. Times are
medians of repeated runs after compilation (compile time reported separately). Never used
to assert anything in tests.

    python benchmarks/run.py [--quick] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

import stiffopt as so
from stiffopt import ilqr
from stiffopt.experiments import brachiation as bx
from stiffopt.solver import initial_controls, traced_options


def time_iteration(N, repeats=5):
    prob = bx.swing_problem(N=N)
    data = prob.data()
    opts = traced_options(bx.SOLVER_OPTIONS)
    us = initial_controls(prob, np.zeros(2))
    t0 = time.perf_counter()
    st = ilqr.jit_init(prob, data, us, opts)
    st = ilqr.jit_step(prob, data, st, opts)
    jax.block_until_ready(st.cost)
    compile_s = time.perf_counter() - t0
    d = jax.jit(ilqr.derivatives, static_argnums=0)
    b = jax.jit(ilqr.backward_pass, static_argnums=0)
    f = jax.jit(ilqr.forward_pass, static_argnums=0)
    der = d(prob, data, st.xs, st.us)
    jax.block_until_ready(b(prob, data, der, st.us, st.l, 1e-2))
    jax.block_until_ready(f(prob, data, st.xs, st.us, st.l, st.L, 1.0))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        der = d(prob, data, st.xs, st.us)
        out = b(prob, data, der, st.us, st.l, 1e-2)
        r = f(prob, data, st.xs, st.us, out[0], out[1], 1.0)
        jax.block_until_ready(r)
        ts.append(time.perf_counter() - t)
    # changing numbers (dt, x0, weights) must not recompile
    before = ilqr.jit_step._cache_size()
    p2 = dict(prob.params)
    p2["R2"] = 0.02
    ilqr.jit_step(prob, prob.replace(params=p2).data(durations=[0.7]), st, opts)
    recompiled = ilqr.jit_step._cache_size() != before
    return {"N": N, "iteration_s": float(np.median(ts)),
            "per_node_us": float(np.median(ts)) / N * 1e6, "compile_s": compile_s,
            "recompiled_on_new_numbers": recompiled}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="bench")
    a = ap.parse_args()
    Ns = [100, 200] if a.quick else [100, 200, 400, 800, 1600, 3200]
    rows = [time_iteration(N, repeats=2 if a.quick else 5) for N in Ns]
    head = f"{'N':>6} {'iteration [ms]':>15} {'per node [us]':>14} {'compile [s]':>12} recompiled"
    print(head)
    lines = []
    for r in rows:
        line = (f"{r['N']:6d} {1e3 * r['iteration_s']:15.2f} {r['per_node_us']:14.2f} "
                f"{r['compile_s']:12.1f} {r['recompiled_on_new_numbers']}")
        print(line)
        lines.append(line)
    machine = {"processor": platform.processor() or platform.machine(),
               "cores": __import__("os").cpu_count(), "jax": jax.__version__,
               "python": platform.python_version()}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    entries = [{"name": f"ilqr_iteration_N{r['N']}", "peer": None, "ours_s": r["iteration_s"],
                "peer_s": None, "ratio": None, "ours_J": None, "peer_J": None, **r} for r in rows]
    (out / "bench.json").write_text(json.dumps({"machine": machine, "entries": entries}, indent=2))
    if not a.quick:
        md = ["# Benchmark results", "", f"Machine: {machine}", "",
              "One iLQR iteration (derivatives + backward pass + one forward pass) of the "
              "single-swing brachiation problem (n = 8, m = 2, RK4), median of 5:", "",
              "```", head, *lines, "```"]
        (Path(__file__).parent / "RESULTS.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
