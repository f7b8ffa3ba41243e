"""Throughput of ``stiffopt sweep``: in-process loop, ``--workers 0``, Dask with 1 and 2 workers.

One sweep of ``--tasks`` swings (``kappa`` from 500 to 1000 N/m, N = ``--N`` RK4 steps,
duration optimized) is solved by

* ``loop``: the plain Python loop over the public API (``config.build`` +
  ``solve_spatiotemporal`` + gripper error), the baseline;
* ``sweep w0``: ``stiffopt sweep --workers 0`` (the same loop plus the result table);
* ``dask 1w`` / ``dask 2w``: a ``LocalCluster`` of 1 or 2 single-thread worker processes,
  reached with ``--scheduler`` so that the cluster's start and the workers' compilation
  (measured apart, on warm-up tasks) are not in the timed sweep.

Every mode runs after its processes have compiled (steady state); ``--repeats`` alternates
the modes again, to show the spread a shared machine gives. The compilation per worker is
the first task's ``compile_time_s`` (tracing + lowering + XLA, summed over threads) and its
extra wall time over the steady task time, with the persistent cache cold (the in-process
warm-up, on a fresh ``STIFFOPT_CACHE_DIR``) and warm (each Dask worker loads from disk).
Prints a table and writes ``OUT/sweep_scaling.json`` and ``OUT/sweep_scaling.md`` with an
estimate of a 10^4-task study on a cluster from the measured per-task cost.

    python benchmarks/sweep_scaling.py [--tasks 12] [--N 100] [--repeats 2] [--out bench]
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path


def _tasks_file(d: Path, n, N, d_target=0.46, name="tasks.toml"):
    p = d / name
    p.write_text(f"[task]\nN = {N}\nd_target = {d_target}\n[sweep]\n"
                 f"kappa = {{start = 500, stop = 1000, num = {n}}}\n")
    return p


def _loop(tasks):
    """The baseline: a user's loop over the public API."""
    from stiffopt import solve_spatiotemporal
    from stiffopt.config import build
    from stiffopt.sweep_tasks import brachiation_module
    bx = brachiation_module()
    for t in tasks:
        prob, temporal, u0 = build(t["config"])
        sol = solve_spatiotemporal(prob, u0, temporal=temporal, options=bx.SOLVER_OPTIONS,
                                   progress=False)
        bx.gripper_error(sol.x[-1][-1], prob)


def _timed(fn):
    """``(wall s, this process's CPU s, mean load average)`` of ``fn()``."""
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return (time.perf_counter() - t0, time.process_time() - c0,
            (load0 + os.getloadavg()[0]) / 2)


def _first_tasks(rows):
    """Per worker: its first task's row (the one that compiled)."""
    first = {}
    for r in sorted(rows, key=lambda r: r["structure_task"]):
        first.setdefault(r["worker"], r)
    return first


def _worker_memory(client):
    import psutil
    return client.run(lambda: psutil.Process().memory_info().rss / 2 ** 20)


def measure(args, work: Path) -> dict:
    import logging

    from dask.distributed import Client

    from stiffopt import sweep
    from stiffopt.sweep_results import read_rows
    quiet = dict(progress=False, echo=lambda *a: None)
    logging.getLogger("distributed").setLevel(logging.ERROR)
    path = _tasks_file(work, args.tasks, args.N)
    tasks = sweep.load_tasks(path)
    n = len(tasks)
    auto = Path("/proc/sys/kernel/sched_autogroup_enabled")
    res = {"tasks": n, "N": args.N, "cores": os.cpu_count(), "runs": [], "compile": {},
           "autogroup": auto.exists() and auto.read_text().strip() == "1"}
    t_cold, _, _ = _timed(lambda: _loop(tasks[:1]))            # compiles (cold disk cache)
    res["compile"]["in_process_cold_first_task_s"] = t_cold
    clusters = {}
    for w in (1, 2):
        t0 = time.perf_counter()
        cl = sweep.local_cluster(w)
        client = Client(cl)
        client.wait_for_workers(w)
        start = time.perf_counter() - t0
        warm = _tasks_file(work, 2 * w, args.N, d_target=0.45, name=f"warm{w}.toml")
        sweep.run(warm, work / f"warm{w}", scheduler=cl.scheduler_address, chunk=1, **quiet)
        rows = read_rows(work / f"warm{w}" / "results.parquet")
        first = _first_tasks(rows)
        if len(first) < w:
            raise RuntimeError(f"warm-up reached {len(first)} of {w} workers")
        steady = min(r["task_time_s"] for r in rows if r["structure_task"] > 1) \
            if any(r["structure_task"] > 1 for r in rows) else float("nan")
        res["compile"][f"dask_{w}w"] = {
            "cluster_start_s": start,
            "first_task_s": [r["task_time_s"] for r in first.values()],
            "compile_time_s": [r["compile_time_s"] for r in first.values()],
            "cache_hits": [r["cache_hits"] for r in first.values()],
            "programs": [r["compiles"] for r in first.values()], "steady_task_s": steady}
        clusters[w] = (cl, client)
    try:
        for rep in range(args.repeats):
            modes = [("loop", lambda: _loop(tasks), None),
                     ("sweep w0", lambda rep=rep: sweep.run(path, work / f"w0_{rep}", workers=0,
                                                            **quiet), None)]
            for w, (cl, _) in clusters.items():
                d = work / f"d{w}_{rep}"
                modes.append((f"dask {w}w", lambda d=d, cl=cl: sweep.run(
                    path, d, scheduler=cl.scheduler_address, **quiet), d))
            for name, fn, d in modes[rep % 2:] + modes[:rep % 2]:     # alternate the order
                wall, cpu, load = _timed(fn)
                if d is not None:         # CPU of the workers (and of this process: scheduler)
                    cpu += sum(r["cpu_time_s"] for r in read_rows(d / "results.parquet"))
                res["runs"].append({"repeat": rep, "mode": name, "wall_s": wall,
                                    "tasks_per_s": n / wall, "cpu_per_task_s": cpu / n,
                                    "load": load})
                print(f"  repeat {rep}: {name:9s} {wall:7.2f} s ({n / wall:.3f} tasks/s, "
                      f"CPU {cpu / n:.3f} s/task, load {load:.1f})", flush=True)
        res["worker_rss_mib"] = {w: list(_worker_memory(c).values())
                                 for w, (_, c) in clusters.items()}
    finally:
        for cl, client in clusters.values():
            client.close()
            cl.close()
    return res


def summarize(res: dict) -> dict:
    by = {}
    for r in res["runs"]:
        by.setdefault(r["mode"], []).append(r)
    s = {}
    for rep in sorted({r["repeat"] for r in res["runs"]}):
        m = {r["mode"]: r["wall_s"] for r in res["runs"] if r["repeat"] == rep}
        c = {r["mode"]: r["cpu_per_task_s"] for r in res["runs"] if r["repeat"] == rep}
        s[rep] = {"speedup_2w_over_1w": m["dask 1w"] / m["dask 2w"],
                  "overhead_dask_1w_vs_loop": m["dask 1w"] / m["loop"] - 1,
                  "overhead_w0_vs_loop": m["sweep w0"] / m["loop"] - 1,
                  "cpu_overhead_dask_1w_vs_loop": c["dask 1w"] / c["loop"] - 1,
                  "cpu_overhead_dask_2w_vs_loop": c["dask 2w"] / c["loop"] - 1,
                  "per_task_loop_s": m["loop"] / res["tasks"],
                  "cpu_per_task_loop_s": c["loop"]}
    return s


def cluster_estimate(res, s, tasks=10_000) -> list:
    """A study of ``tasks`` tasks on W workers: compile once per worker (in parallel), then
    the tasks at the measured CPU cost, ideal and with the measured 2-worker CPU inflation."""
    import math
    per = min(v["cpu_per_task_loop_s"] for v in s.values())
    comp = res["compile"]
    cold = comp["in_process_cold_first_task_s"]
    warm = max(comp["dask_2w"]["first_task_s"])
    mem = max(max(v) for v in res["worker_rss_mib"].values())
    infl = 1 + max(max(v["cpu_overhead_dask_2w_vs_loop"], 0.0) for v in s.values())
    lines = [f"Per task (CPU seconds, steady, best repeat): {per:.2f} s; first task of a worker "
             f"{cold:.0f} s with a cold compilation cache, {warm:.0f} s loading it from disk; "
             f"worker memory {mem:.0f} MiB; CPU per task with 2 workers at once: x{infl:.2f}.",
             "", "| workers | chunks (default) | time, ideal | time with the 2-worker CPU "
             "inflation | memory |", "|---|---|---|---|---|"]
    for w in (16, 64, 256):
        size = max(1, min(16, math.ceil(tasks / (4 * w))))
        lines.append(f"| {w} | {math.ceil(tasks / size)} of {size} | "
                     f"{(warm + tasks * per / w) / 60:.1f} min | "
                     f"{(warm + tasks * per * infl / w) / 60:.1f} min | "
                     f"{w * mem / 1024:.1f} GiB |")
    over = max(max(v["cpu_overhead_dask_1w_vs_loop"], 0.0) for v in s.values())
    lines += ["", f"The first worker to compile pays {cold:.0f} s, the rest load from a shared "
              "cache folder (STIFFOPT_CACHE_DIR on a shared disk) or compile in parallel; "
              f"the sweep's measured overhead is {100 * over:.1f} % of the CPU time per task "
              f"({1000 * over * per:.0f} ms), and one CSV row is about 250 bytes."]
    return lines


def report(res, s) -> str:
    lines = [f"# Sweep scaling ({res['tasks']} tasks, N = {res['N']} RK4, duration optimized; "
             f"{res['cores']} cores shared with other jobs: see the load column)", "",
             *(["The kernel groups processes by session (sched_autogroup): where other "
                "sessions keep the cores busy, the workers of this one share one session's CPU "
                "share and the 2-worker wall-clock speedup measures that share, not the "
                "sweep; the CPU time per task does not depend on it.", ""]
               if res.get("autogroup") else []),
             "| repeat | mode | wall [s] | tasks/s | CPU s/task (all processes) | load avg |",
             "|---|---|---|---|---|---|"]
    for r in res["runs"]:
        lines.append(f"| {r['repeat']} | {r['mode']} | {r['wall_s']:.2f} | "
                     f"{r['tasks_per_s']:.3f} | {r['cpu_per_task_s']:.3f} | {r['load']:.1f} |")
    lines += ["", "| repeat | 2w / 1w speedup (target >= 1.8) | Dask 1w overhead vs loop, wall "
              "(target < 10 %) | same, CPU | Dask 2w CPU overhead | sweep w0 overhead, wall |",
              "|---|---|---|---|---|---|"]
    for rep, v in s.items():
        lines.append(f"| {rep} | {v['speedup_2w_over_1w']:.2f} | "
                     f"{100 * v['overhead_dask_1w_vs_loop']:+.1f} % | "
                     f"{100 * v['cpu_overhead_dask_1w_vs_loop']:+.1f} % | "
                     f"{100 * v['cpu_overhead_dask_2w_vs_loop']:+.1f} % | "
                     f"{100 * v['overhead_w0_vs_loop']:+.1f} % |")
    c = res["compile"]
    lines += ["", "Compilation per worker (first task):", "",
              f"* in process, cold cache: {c['in_process_cold_first_task_s']:.1f} s"]
    for w in (1, 2):
        d = c[f"dask_{w}w"]
        lines.append(f"* Dask {w}w (cluster start {d['cluster_start_s']:.1f} s), warm disk "
                     f"cache: first task " + ", ".join(f"{x:.1f}" for x in d["first_task_s"])
                     + " s; compile time " + ", ".join(f"{x:.1f}" for x in d["compile_time_s"])
                     + f" s; {d['programs'][0]} programs, {d['cache_hits'][0]} from the cache; "
                       f"steady task {d['steady_task_s']:.2f} s")
    lines += ["", "## A 10^4-task study on a cluster (estimate)", ""] + cluster_estimate(res, s)
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", type=int, default=40)
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default="bench")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        os.environ["STIFFOPT_CACHE_DIR"] = str(work / "jax_cache")  # cold, shared by workers
        res = measure(args, work)
    s = summarize(res)
    md = report(res, s)
    print(md)
    (out / "sweep_scaling.json").write_text(json.dumps({**res, "summary": s}, indent=2))
    (out / "sweep_scaling.md").write_text(md)
    print(f"wrote {out / 'sweep_scaling.json'} and {out / 'sweep_scaling.md'}")


if __name__ == "__main__":
    main()
