"""stiffopt benchmarks: time per iLQR iteration against N, and the no-recompile check.

Prints a table and writes ``OUT/bench.json`` and ``OUT/RESULTS.md``; the committed
``benchmarks/RESULTS.md`` is refreshed only with ``--update-docs``. Times are
medians of repeated runs after compilation (compile time reported separately). Never used
to assert anything in tests.

    python benchmarks/run.py [--quick] [--out DIR] [--update-docs]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

import stiffopt as so
from stiffopt import ilqr
from stiffopt.problems import brachiation as bx
from stiffopt.io import atomic_write, write_outputs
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
    peer = [ipopt_solve(N, fixed, repeats=2)]     # built once, timed over 2 re-solves
    ours_s, peer_s = float(np.median(runs)), peer[0]["solve_s"]
    return {"name": f"swing_free_T{'_fixed_stiffness' if fixed else ''}_N{N}",
            "peer": "casadi+ipopt", "ours_s": ours_s, "peer_s": peer_s,
            "ratio": peer_s / ours_s, "ours_J": sol.cost, "peer_J": peer[0]["J"],
            "ours_T": sol.final_time, "peer_T": peer[0]["T"], "ours_setup_s": setup,
            "peer_setup_s": peer[0]["setup_s"], "peer_first_s": peer[0]["first_s"], "ours_iterations": sol.iterations,
            "peer_iterations": peer[0]["iterations"], "peer_status": peer[0]["status"]}


def outer_methods(N):
    """The paper's gradient descent on beta (eq. 30) against the quasi-Newton outer update,
    with the default inexact inner solves and with every inner solve run to ``tol``."""
    prob = bx.swing_problem(N=N)
    out = []
    for label, method, kw in (
            ("quasi-newton", "quasi-newton", {}),
            ("quasi-newton_exact_inner", "quasi-newton", {"inexact_tol": None}),
            ("quasi-newton_identity_start", "quasi-newton", {"exact_hessian": False}),
            ("gradient", "gradient", {"learning_rate": 0.002})):
        t = so.TemporalOptions(method=method, tol=1e-5, trust_radius=0.05, max_outer=60, **kw)
        so.solve_spatiotemporal(prob, np.zeros(2), temporal=t,
                                options=bx.SOLVER_OPTIONS._replace(max_iter=1))
        t0 = time.perf_counter()
        sol = so.solve_spatiotemporal(prob, np.zeros(2), temporal=t, options=bx.SOLVER_OPTIONS)
        wall = time.perf_counter() - t0
        out.append({"name": f"outer_{label}_N{N}", "peer": None, "ours_s": wall,
                    "peer_s": None, "ratio": None, "ours_J": sol.cost, "peer_J": None,
                    "T": sol.final_time, "outer_iterations": sol.info["outer_iterations"],
                    "inner_iterations": sol.iterations, "status": sol.status.name})
    return out


def compile_times():
    """Compilation of each paper experiment's temporal solve, cold and from the persistent
    cache: the first one-iteration solve (in a fresh cache folder) minus the same solve
    again (in-memory cache warm), then the same after ``jax.clear_caches()`` (compiled code
    loaded from disk, as in a second run of a script)."""
    import tempfile

    from stiffopt.problems import hopping, multiswing
    cases = {"single swing, free T (N 400)": (bx.swing_problem(N=400), None),
             "fixed stiffness, free T and u2 (N 400)": (
                 bx.swing_problem(N=400, fixed_stiffness=True),
                 so.TemporalOptions(free_params=("u2",), param_bounds={"u2": (0.0, np.pi / 2)})),
             "multi-swing, free T1 T2 Tf (dt 5 ms)": (multiswing.multiswing_problem(0.005), None),
             "hopping cycle, free T1 Tf": (hopping.cycle_problem(), None)}
    one = so.ILQROptions(max_iter=1)
    previous = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="stiffopt-cache-"))
    out = []
    try:
        for name, (prob, t) in cases.items():
            t = dataclasses.replace(t or so.TemporalOptions(), max_outer=1)

            def call():
                t0 = time.perf_counter()
                so.solve_spatiotemporal(prob, None, temporal=t, options=one)
                return time.perf_counter() - t0
            first, second = call(), call()
            jax.clear_caches()
            from_disk = call()
            out.append({"name": f"compile: {name}", "peer": None, "ours_s": first - second,
                        "peer_s": None, "ratio": None, "ours_J": None, "peer_J": None,
                        "first_call_s": first, "second_call_s": second,
                        "cached_compile_s": from_disk - second})
    finally:
        jax.config.update("jax_compilation_cache_dir", previous)
    return out


def batched_sweep(N=100, B=31, with_vmap=True):
    """The 31-target reachable-range sweep with ``solve_spatiotemporal_batch`` against one
    unbatched temporal solve (median of 3 targets): in the default mode of this machine
    (``auto``: a loop over the unbatched solver on a CPU) and, with ``with_vmap``, as one
    ``vmap``-ed program (the accelerator path)."""
    import jax.numpy as jnp

    from stiffopt.experiments import swing
    from stiffopt.hybrid import batch_data
    targets = np.round(np.linspace(0.35, 0.65, B), 3)
    prob = bx.swing_problem(N=N)
    base = prob.data()

    def batch(size, ts):
        data = batch_data(base, size)
        data.params["target"] = jnp.stack([jnp.array([d, 0.0, 0.0, 0.0]) for d in ts])
        return data, (jnp.zeros((size, N, prob.control_dim)),)

    def run(mode, ts):
        data, us = batch(len(ts), ts)
        t0 = time.perf_counter()
        st, _ = so.solve_spatiotemporal_batch(prob, data, us, temporal=swing.TEMPORAL,
                                              options=bx.SOLVER_OPTIONS, mode=mode)
        jax.block_until_ready(st.cost)
        return time.perf_counter() - t0, np.asarray(st.cost)

    def single(d):
        p = prob.replace(params=dict(base.params, target=jnp.array([d, 0.0, 0.0, 0.0])))
        t0 = time.perf_counter()
        so.solve_spatiotemporal(p, temporal=swing.TEMPORAL, options=bx.SOLVER_OPTIONS)
        return time.perf_counter() - t0

    c1 = single(targets[B // 2])                      # includes compilation
    t_one = float(np.median([single(targets[i]) for i in (B // 4, B // 2, (3 * B) // 4)]))
    mode = "loop" if jax.default_backend() == "cpu" else "vmap"
    t_auto, costs = run("auto", targets)
    out = {"name": f"range_sweep_batched_{B}_targets_N{N}", "peer": "one target (median of 3)",
           "ours_s": t_auto, "peer_s": t_one, "ratio": t_auto / t_one, "ours_J": None,
           "peer_J": None, "auto_mode": mode, "first_single_s": c1,
           "sequential_estimate_s": B * t_one, "vmap_s": None, "vmap_first_s": None,
           "note": "ratio = batched time / single time (target < 5)"}
    if with_vmap:
        out["vmap_first_s"] = run("vmap", targets)[0]    # includes compilation
        t_vmap, costs_v = run("vmap", targets)
        out["vmap_s"] = t_vmap
        out["vmap_max_rel_cost_diff"] = float(np.max(np.abs(costs_v - costs) / np.abs(costs)))
    return out


def machine_description():
    import importlib.metadata as md
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    vers = {"python": platform.python_version()}
    for pkg in ("jax", "jaxlib", "numpy", "casadi", "crocoddyl", "pin"):
        try:
            vers[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            vers[pkg] = None
    return {"cpu": cpu, "cores": __import__("os").cpu_count(), **vers}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="bench")
    ap.add_argument("--update-docs", action="store_true",
                    help="also refresh the committed benchmarks/RESULTS.md (default: only "
                         "OUT/RESULTS.md)")
    a = ap.parse_args()
    comp = [] if a.quick else compile_times()
    for e in comp:
        print(f"{e['name']}: {e['ours_s']:.1f} s cold, {e['cached_compile_s']:.1f} s from the "
              f"persistent cache (first call {e['first_call_s']:.1f} s, second "
              f"{e['second_call_s']:.2f} s)")
    Ns = [50, 100] if a.quick else [100, 200, 400, 800, 1600, 3200]
    rows = [time_iteration(N, repeats=2 if a.quick else 5) for N in Ns]
    head = f"{'N':>6} {'iteration [ms]':>15} {'per node [us]':>14} {'first call [s]':>12} recompiled"
    print(head)
    lines = []
    for r in rows:
        line = (f"{r['N']:6d} {1e3 * r['iteration_s']:15.2f} {r['per_node_us']:14.2f} "
                f"{r['compile_s']:12.1f} {r['recompiled_on_new_numbers']}")
        print(line)
        lines.append(line)
    entries = comp + [{"name": f"ilqr_iteration_N{r['N']}", "peer": None, "ours_s": r["iteration_s"],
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
    e = batched_sweep(50 if a.quick else 100, 3 if a.quick else 31, with_vmap=not a.quick)
    entries.append(e)
    print(f"{e['name']}: batched ({e['auto_mode']}) {e['ours_s']:.2f} s vs one target "
          f"{e['peer_s']:.2f} s (ratio {e['ratio']:.2f}; batch size x one: "
          f"{e['sequential_estimate_s']:.1f} s"
          + (f"; as one vmap-ed program: {e['vmap_s']:.1f} s)" if e["vmap_s"] else ")"))
    try:
        import crocoddyl  # noqa: F401
        have_croc = True
    except ImportError:
        have_croc = False
        print("crocoddyl not installed (pip install 'stiffopt[bench]'): peer comparison skipped")
    croc_lines = []
    if have_croc:
        import sys
        sys.path.insert(0, str(Path(__file__).parent))
        import crocoddyl_peer as cp
        rows = cp.entries((100,) if a.quick else (100, 400), repeats=2 if a.quick else 5)
        rows += cp.state_dimension((2, 8) if a.quick else (2, 4, 8, 16, 32),
                                   N=100 if a.quick else 400, repeats=2 if a.quick else 5)
        croc_lines = cp.table(rows)
        print("\n".join(croc_lines))
        entries.extend(rows)
    ms_entry = None
    if have_casadi and not a.quick:
        import sys
        sys.path.insert(0, str(Path(__file__).parent))
        import casadi_multiswing
        ms_entry = casadi_multiswing.compare(0.01)
        entries.append(ms_entry)
        print(f"{ms_entry['name']}: stiffopt {ms_entry['ours_s']:.1f} s (J {ms_entry['ours_J']:.3f}, "
              f"Tf {ms_entry['ours_T_f']:.3f}) vs IPOPT {ms_entry['peer_s']:.1f} s "
              f"(J {ms_entry['peer_J']:.3f}, Tf {ms_entry['peer_T_f']:.3f})")
    if not a.quick:
        for e in outer_methods(100):
            entries.append(e)
            print(f"{e['name']}: {e['ours_s']:.1f} s, J {e['ours_J']:.5f}, T {e['T']:.4f}, "
                  f"{e['outer_iterations']} outer / {e['inner_iterations']} inner, {e['status']}")
    machine = machine_description()
    out = Path(a.out)
    atomic_write(out / "bench.json", json.dumps({"machine": machine, "entries": entries},
                                                indent=2))
    if not a.quick:
        md = ["# Benchmark results", "", f"Machine: {machine}", "",
              "Compilation of each experiment's temporal solve (first call minus second; "
              "'cached': the same after jax.clear_caches(), loading the persistent compilation cache "
              "as a second run of a script does):", "",
              "| experiment | cold [s] | cached [s] |", "|---|---|---|",
              *[f"| {e['name'][9:]} | {e['ours_s']:.1f} | {e['cached_compile_s']:.1f} |"
                for e in comp], "",
              "One iLQR iteration (derivatives + backward pass + one forward pass) of the "
              "single-swing brachiation problem (n = 8, m = 2, RK4), median of 5:", "",
              "```", head, *lines, "```", "",
              "Crocoddyl (C++ models only) against the same problems in stiffopt; passes of "
              "each solver's loop (local models, backward pass, line search; Crocoddyl's "
              "`iter` + 1 where it converged), final cost, solve time and time per pass per "
              "node. `double_pendulum_*`: the pendulum written in closed form; "
              "`double_pendulum_lagrangian_*`: derived by autodiff from its Lagrangian:", "",
              "```", *croc_lines, "```", "", "Peers and internal comparisons:", "",
              "| name | peer | ours [s] | peer [s] | peer/ours | ours J | peer J |",
              "|---|---|---|---|---|---|---|"]
        for e in entries:
            if e["name"].startswith(("ilqr_iteration", "compile")) or \
                    (e["peer"] or "").startswith("crocoddyl"):
                continue
            f = lambda v: "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))  # noqa: E731
            md.append(f"| {e['name']} | {f(e['peer'])} | {f(e['ours_s'])} | {f(e['peer_s'])} | "
                      f"{f(e['ratio'])} | {f(e['ours_J'])} | {f(e['peer_J'])} |")
        for e in entries:
            if e["name"].startswith("multiswing"):
                md += ["", f"Multi-phase brachiation, free T1, T2, Tf ({e['name']}): stiffopt "
                       f"T1 {e['ours_T_switch'][0]:.3f} s, Tf {e['ours_T_f']:.3f} s, J {e['ours_J']:.3f} "
                       f"({e['ours_outer_iterations']} outer / {e['ours_inner_iterations']} inner "
                       f"iterations, {e['ours_status']}); IPOPT T1 {e['peer_T_switch'][0]:.3f} s, "
                       f"Tf {e['peer_T_f']:.3f} s, J {e['peer_J']:.3f} ({e['peer_iterations']} "
                       f"iterations, {e['peer_status']}). Grasp errors stiffopt "
                       + ", ".join(f"{v:.4f}" for v in e["ours_grasp_errors_m"]) + " m, IPOPT "
                       + ", ".join(f"{v:.4f}" for v in e["peer_grasp_errors_m"]) + " m."]
            if e["name"].startswith("range_sweep"):
                md += ["", f"Reachable-range sweep ({e['name']}): `solve_spatiotemporal_batch` "
                       f"in its default mode here ({e['auto_mode']}) {e['ours_s']:.2f} s, one "
                       f"unbatched target {e['peer_s']:.2f} s, ratio {e['ratio']:.2f}"
                       + (f"; as one vmap-ed program {e['vmap_s']:.1f} s (first call, with "
                          f"compilation, {e['vmap_first_s']:.1f} s; costs equal to "
                          f"{e['vmap_max_rel_cost_diff']:.1e} relative)" if e["vmap_s"] else "")
                       + f"; first single solve (compilation) {e['first_single_s']:.1f} s."]
        md += ["", "The `first call` column of the iteration table includes loading from the "
               "persistent compilation cache where earlier runs on the machine filled it; the "
               "cold compilation times are in the compilation table. Multi-swing: one run each "
               "(ours includes the first call of its temporal step). Produced by "
               "`python benchmarks/run.py` (or `stiffopt bench`); see docs/findings.md for what "
               "limits the ratios."]
        results = Path(__file__).parent / "RESULTS.md"
        keep = ""                       # the suite's section (benchmarks/suite/run.py) stays
        if results.exists() and "<!-- suite:begin -->" in results.read_text():
            text = results.read_text()
            keep = "\n" + text[text.index("<!-- suite:begin -->"):]
        write_outputs("\n".join(md) + "\n" + keep, out / "RESULTS.md", results, a.update_docs)


if __name__ == "__main__":
    main()
