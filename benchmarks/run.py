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
    p2["R2"] = 0.02  # a Python float where the problem had an array: must not recompile
    ilqr.jit_step(prob, prob.replace(params=p2).data(durations=[0.7]), st, opts)
    recompiled = ilqr.jit_step._cache_size() != before
    return {"N": N, "iteration_s": float(np.median(ts)),
            "per_node_us": float(np.median(ts)) / N * 1e6, "compile_s": compile_s,
            "recompiled_on_new_numbers": recompiled}


def peer_casadi(N, fixed=False):
    """stiffopt vs CasADi + IPOPT on the single swing with free T (same model, RK4, N)."""
    import sys
    sys.path.insert(0, str(Path(__file__).parent))
    from casadi_swing import solve as ipopt_solve

    from stiffopt.experiments import swing
    prob = bx.swing_problem(N=N, fixed_stiffness=fixed)
    t_opts = swing.TEMPORAL if not fixed else so.TemporalOptions(
        trust_radius=0.05, tol=1e-5, free_params=("u2",), param_bounds={"u2": (0.0, np.pi / 2)})
    u0 = np.zeros(prob.control_dim)
    t0 = time.perf_counter()
    so.solve_spatiotemporal(prob, u0, temporal=t_opts, options=bx.SOLVER_OPTIONS.__class__(
        **{**bx.SOLVER_OPTIONS._asdict(), "max_iter": 1}))
    setup = time.perf_counter() - t0           # compilation (and one tiny solve)
    runs = []
    for _ in range(2):
        t0 = time.perf_counter()
        sol = so.solve_spatiotemporal(prob, u0, temporal=t_opts, options=bx.SOLVER_OPTIONS)
        runs.append(time.perf_counter() - t0)
    peer = [ipopt_solve(N, fixed) for _ in range(2)]
    ours_s, peer_s = float(np.median(runs)), float(np.median([p["solve_s"] for p in peer]))
    return {"name": f"swing_free_T{'_fixed_stiffness' if fixed else ''}_N{N}",
            "peer": "casadi+ipopt", "ours_s": ours_s, "peer_s": peer_s,
            "ratio": peer_s / ours_s, "ours_J": sol.cost, "peer_J": peer[0]["J"],
            "ours_T": sol.final_time, "peer_T": peer[0]["T"], "ours_setup_s": setup,
            "peer_setup_s": peer[0]["setup_s"], "ours_iterations": sol.iterations,
            "peer_iterations": peer[0]["iterations"], "peer_status": peer[0]["status"]}


def outer_methods(N):
    """The paper's gradient descent on beta (eq. 30) against the quasi-Newton outer update."""
    prob = bx.swing_problem(N=N)
    out = []
    for method, kw in (("quasi-newton", {}), ("gradient", {"learning_rate": 0.002})):
        t = so.TemporalOptions(method=method, tol=1e-5, trust_radius=0.05, max_outer=60, **kw)
        so.solve_spatiotemporal(prob, np.zeros(2), temporal=t, options=bx.SOLVER_OPTIONS.__class__(
            **{**bx.SOLVER_OPTIONS._asdict(), "max_iter": 1}))
        t0 = time.perf_counter()
        sol = so.solve_spatiotemporal(prob, np.zeros(2), temporal=t, options=bx.SOLVER_OPTIONS)
        out.append({"name": f"outer_{method}_N{N}", "peer": None, "ours_s": time.perf_counter() - t0,
                    "peer_s": None, "ratio": None, "ours_J": sol.cost, "peer_J": None,
                    "T": sol.final_time, "outer_iterations": sol.info["outer_iterations"],
                    "inner_iterations": sol.iterations, "status": sol.status.name})
    return out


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
    entries = [{"name": f"ilqr_iteration_N{r['N']}", "peer": None, "ours_s": r["iteration_s"],
                "peer_s": None, "ratio": None, "ours_J": None, "peer_J": None, **r} for r in rows]
    try:
        import casadi  # noqa: F401
        have_casadi = True
    except ImportError:
        have_casadi = False
        print("casadi not installed (pip install 'stiffopt[bench]'): peer comparison skipped")
    Np = 100 if a.quick else 400
    if have_casadi:
        for fixed in ((False,) if a.quick else (False, True)):
            e = peer_casadi(Np, fixed)
            entries.append(e)
            print(f"{e['name']}: stiffopt {e['ours_s']:.2f} s (J {e['ours_J']:.5f}, T "
                  f"{e['ours_T']:.4f}) vs CasADi/IPOPT {e['peer_s']:.2f} s (J {e['peer_J']:.5f}, "
                  f"T {e['peer_T']:.4f}); speed ratio peer/ours {e['ratio']:.2f}")
    if not a.quick:
        for e in outer_methods(100):
            entries.append(e)
            print(f"{e['name']}: {e['ours_s']:.1f} s, J {e['ours_J']:.5f}, T {e['T']:.4f}, "
                  f"{e['outer_iterations']} outer / {e['inner_iterations']} inner, {e['status']}")
    machine = {"processor": platform.processor() or platform.machine(),
               "cores": __import__("os").cpu_count(), "jax": jax.__version__,
               "python": platform.python_version()}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps({"machine": machine, "entries": entries}, indent=2))
    if not a.quick:
        md = ["# Benchmark results", "", f"Machine: {machine}", "",
              "One iLQR iteration (derivatives + backward pass + one forward pass) of the "
              "single-swing brachiation problem (n = 8, m = 2, RK4), median of 5:", "",
              "```", head, *lines, "```", "", "Peers and internal comparisons:", "",
              "| name | peer | ours [s] | peer [s] | peer/ours | ours J | peer J |",
              "|---|---|---|---|---|---|---|"]
        for e in entries:
            if e["name"].startswith("ilqr_iteration"):
                continue
            f = lambda v: "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))  # noqa: E731
            md.append(f"| {e['name']} | {f(e['peer'])} | {f(e['ours_s'])} | {f(e['peer_s'])} | "
                      f"{f(e['ratio'])} | {f(e['ours_J'])} | {f(e['peer_J'])} |")
        (Path(__file__).parent / "RESULTS.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
