r"""Tutorial: a sweep on Dask, then co-design -- J* of a brachiation swing against kappa.

The swing of :mod:`stiffopt.problems.brachiation` from the bar at 0.42 m to one at 0.50 m,
its duration optimized for each design, is solved for several MACCEPA spring constants
``kappa`` by :func:`stiffopt.sweep.run`: once on a :class:`dask.distributed.LocalCluster`
of ``--workers`` single-thread processes and once in this process (``--workers 0``); the
two ``results.parquet`` tables are read with pyarrow and compared. Then
:func:`stiffopt.solve_codesign` optimizes ``kappa`` itself (L-BFGS-B with envelope
gradients, the same task, solver settings and duration optimization as the sweep's rows),
started from the paper's 771 N/m, and its optimum is marked on the sweep's curve.

Run:  python examples/sweep_dask.py [--quick] [--out DIR] [--workers 2]
"""
import argparse
import shutil
import time
from pathlib import Path

import numpy as np

import stiffopt as so
import stiffopt.sweep  # noqa: F401 (so.sweep)

# --8<-- [start:tasks]
TASKS = """\
[task]
d_start = 0.42
d_target = 0.50
N = {N}

[sweep]
kappa = {kappa}       # spring constant [N/m]
"""
# --8<-- [end:tasks]


def sweep(out: Path, N: int, kappa: list, workers: int):
    """Run the sweep afresh into ``out``: its rows ``{column: list}`` ordered by kappa, and
    the seconds it took (the cluster's start and the compilations included)."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    shutil.rmtree(out / "results", ignore_errors=True)   # a fresh run (sweeps resume)
    # --8<-- [start:sweep]
    out.mkdir(parents=True, exist_ok=True)
    (out / "tasks.toml").write_text(TASKS.format(N=N, kappa=kappa))
    t0 = time.perf_counter()
    so.sweep.run(out / "tasks.toml", out / "results", workers=workers, progress=False)
    table = pq.read_table(out / "results" / "results.parquet")
    rows = table.take(pc.sort_indices(table, [("kappa", "ascending")])).to_pydict()
    # --8<-- [end:sweep]
    return rows, time.perf_counter() - t0


def codesign(N: int, bounds):
    """Co-design kappa on the sweep's task from the nominal 771 N/m."""
    from stiffopt.config import build, validate
    from stiffopt.problems import brachiation as bx
    # --8<-- [start:codesign]
    cfg = validate({"task": {"d_start": 0.42, "d_target": 0.50, "N": N}})
    problem, temporal, u0 = build(cfg)      # the task a sweep row solves
    r = so.solve_codesign(problem, free_params=("act.kappa",),
                          param_bounds={"act.kappa": bounds}, u_init=u0,
                          temporal=temporal, options=bx.SOLVER_OPTIONS)
    # --8<-- [end:codesign]
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 values of kappa (for CI)")
    ap.add_argument("--out", default="examples/out", help="folder for the figure and sweeps")
    ap.add_argument("--workers", type=int, default=2, help="Dask worker processes")
    a = ap.parse_args(argv)
    out = Path(a.out)
    N = 100   # --quick too: the structure CI's other swing tests compile (their cache)
    kappa = [500.0, 800.0, 1100.0] if a.quick else [400.0, 600.0, 800.0, 1000.0, 1200.0]
    rows = {}
    seconds = {}
    for w in sorted({0, a.workers}):
        rows[w], seconds[w] = sweep(out / f"sweep_workers{w}", N, kappa, w)
        print(f"sweep, workers = {w}: {len(rows[w]['kappa'])} tasks in {seconds[w]:.1f} s")
    ref, dask = rows[0], rows[a.workers]
    dJ = np.max(np.abs(np.array(dask["J"]) - ref["J"]) / np.abs(ref["J"]))
    print(f"in process vs {a.workers} Dask workers ({', '.join(sorted(set(dask['worker'])))}): "
          f"max relative difference of J* {dJ:.1e}")
    cols = ["kappa", "J", "T_f", "status", "final_error_m", "iterations"]
    print(" ".join(f"{c:>14}" for c in cols))
    for i in range(len(ref["kappa"])):
        print(" ".join(f"{ref[c][i]:>14.6g}" if isinstance(ref[c][i], float)
                       else f"{ref[c][i]!s:>14}" for c in cols))
    t0 = time.perf_counter()
    r = codesign(N, (min(kappa), max(kappa)))
    t_cd = time.perf_counter() - t0
    k_opt = float(r.params["act.kappa"])
    print(f"co-design: kappa* = {k_opt:.2f} N/m, J* = {r.cost:.5f}, "
          f"{r.evaluations} evaluations, success {r.success}, {t_cd:.1f} s")
    best = int(np.argmin(ref["J"]))
    print(f"grid best: kappa = {ref['kappa'][best]:.0f} N/m, J* = {ref['J'][best]:.5f}")
    res = {"kappa": ref["kappa"], "J": ref["J"], "J_dask": dask["J"],
           "durations": ref["durations"], "durations_dask": dask["durations"],
           "status": ref["status"], "status_dask": dask["status"],
           "workers_dask": sorted(set(dask["worker"])),
           "kappa_codesign": k_opt, "J_codesign": float(r.cost),
           "codesign_success": bool(r.success), "evaluations": int(r.evaluations),
           "sweep_seconds": seconds, "codesign_seconds": t_cd}
    figure(ref, k_opt, r.cost, out / "sweep_dask.png")
    print(f"wrote {out / 'sweep_dask.png'}")
    return res


def figure(rows, k_opt, J_opt, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(rows["kappa"], rows["J"], "o-", color="C0", label="sweep, J* per design (in process; Dask: identical)")
    ax.plot([k_opt], [J_opt], "*", ms=14, color="C3",
            label=f"co-design: {k_opt:.0f} N/m, J* = {J_opt:.3f}")
    ax.axvline(771.0, color="0.6", lw=1, ls=":", label="paper's kappa (771 N/m)")
    ax.set_xlabel("spring constant kappa [N/m]")
    ax.set_yscale("log")
    ax.set_ylabel("optimal cost J* (log scale)")
    ax.set_title("swing 0.42 m -> 0.50 m, duration optimized")
    ax.legend(frameon=False, fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
