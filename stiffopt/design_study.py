r"""A design study of the brachiator's MACCEPA (``stiffopt reproduce design``, issue 17 part 4).

Three questions, each answered by many independent spatio-temporal solves run through
:mod:`stiffopt.sweep` (Dask ``LocalCluster`` by default, ``workers=0`` in-process):

1. **Reachable range** against the spring constant :math:`\kappa` and the lever length
   :math:`B` (variable and fixed stiffness): a grid of :math:`(\kappa, B)` cells times
   bar distances ``d_target``; heat maps of the farthest reachable bar, each cell labelled
   with its reachable interval.
2. **Cost of a swing** :math:`J^*` against the bar distance for three spring constants.
3. **Co-design** (:func:`stiffopt.solve_codesign`): :math:`(\kappa, B)` minimizing the
   equally weighted sum of :math:`J^*` over bars at 0.40-0.60 m, beside the paper's values
   (:math:`\kappa = 771` N/m, :math:`B = 0.03` m, Sect. 4.1 with Table 1), checked against
   the best grid cell of study 1 for the same weighted sum.

Definitions (our choices; the paper only reports the range at the nominal design):

* A bar at ``d_target`` is **reachable** when the optimal swing (durations, and for fixed
  stiffness the constant pre-tension ``u2``, optimized) ends with the gripper within
  :data:`TOLERANCE` = 1 cm of the bar (``final_error_m`` of the discrete optimum, as the
  ``range`` experiment), and its solve did not fail (``ERROR`` / ``NON_FINITE`` rows are not
  reachable). The **reachable range** of a cell is ``[min, max]`` of its reachable grid
  targets (resolution 0.025 m); a cell whose reachable set has holes is marked ``*``.
* Start at the bar 0.42 m away (the paper's), N = 100 RK4 steps (the sweep's throughput
  setting: for the nominal swing RK4 at N = 100 gives J* 2.9797 against 2.9778 at N = 400
  and the same final error, docs/discretization.md), nominal duration 0.8 s, settings of
  :mod:`stiffopt.problems.brachiation`.
* The cost of a design is the solve's own :math:`J^*` (eq. 38): a missed bar shows as a
  large terminal term (:math:`10^4` per m\ :sup:`2`).
* :math:`J^*` and reachability are those of the optimum Algorithm 1 reaches from
  ``u = 0``, ``T = 0.8`` s: a local optimum (at stiff springs a second, slower swing family
  with a ~5x higher cost appears, docs/codesign.md); no multi-start.

The full run has 650 + 90 sweep tasks and two co-designs; ``quick`` a few of each.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .io import atomic_write

TOLERANCE = 0.01
N_STEPS = 100
FULL = {"kappa": [300.0, 500.0, 771.0, 1100.0, 1500.0], "B": [0.015, 0.022, 0.03, 0.04, 0.05],
        "targets": np.round(np.arange(0.35, 0.6501, 0.025), 3).tolist(),
        "cost_kappa": [400.0, 771.0, 1500.0],
        "cost_targets": np.round(np.arange(0.30, 0.6501, 0.025), 3).tolist(),
        "codesign_targets": [0.40, 0.45, 0.50, 0.55, 0.60], "max_iter": 40}
QUICK = {"kappa": [500.0, 771.0], "B": [0.03, 0.05], "targets": [0.40, 0.50, 0.60],
         "cost_kappa": [400.0, 771.0, 1500.0], "cost_targets": [0.40, 0.50, 0.60],
         "codesign_targets": [0.40, 0.60], "max_iter": 3}
BOUNDS = {"act.kappa": (200.0, 3000.0), "act.B": (0.01, 0.08)}
PAPER = {"kappa": 771.0, "B": 0.03}
KINDS = ("variable", "fixed")
FAILED = ("ERROR", "NON_FINITE")


def _toml_list(v) -> str:
    return "[" + ", ".join(("true" if x else "false") if isinstance(x, bool) else repr(float(x))
                           for x in v) + "]"


def write_tasks(path: Path, sweep: dict) -> Path:
    """A ``TASKS.toml`` of :mod:`stiffopt.sweep`: the base task and a ``[sweep]`` grid."""
    lines = ["[task]", f"N = {N_STEPS}", "[temporal]", "optimize = true", "[sweep]",
             'mode = "grid"'] + [f"{k} = {_toml_list(v)}" for k, v in sweep.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, "\n".join(lines) + "\n")
    return path


def _run_sweep(out: Path, name: str, sweep: dict, workers, progress) -> list:
    from . import sweep as sw
    from .sweep_results import read_rows
    d = out / name
    sw.run(write_tasks(out / f"{name}.toml", sweep), d, workers=workers, progress=progress,
           echo=lambda *_: None)
    return read_rows(d / "results.parquet")


def _reachable(row) -> bool:
    e = row.get("final_error_m")
    return row.get("status") not in FAILED and e is not None and np.isfinite(e) and e <= TOLERANCE


def reach_maps(rows, kappas, levers, targets) -> dict:
    """Per kind: ``max``, ``min`` ``(len(kappas), len(levers))`` farthest / nearest
    reachable target (NaN: none), ``holes`` (a gap inside the interval), ``count``,
    ``unconverged`` (some reachable target's solve did not end ``CONVERGED``)."""
    out = {}
    for kind in KINDS:
        fixed = kind == "fixed"
        mx = np.full((len(kappas), len(levers)), np.nan)
        mn, cnt = mx.copy(), np.zeros(mx.shape, int)
        holes, loose = np.zeros(mx.shape, bool), np.zeros(mx.shape, bool)
        for i, k in enumerate(kappas):
            for j, b in enumerate(levers):
                hit = [r for r in rows if r["fixed_stiffness"] == fixed
                       and np.isclose(r["kappa"], k) and np.isclose(r["B"], b)
                       and _reachable(r)]
                ok = sorted(r["d_target"] for r in hit)
                loose[i, j] = any(r.get("status") != "CONVERGED" for r in hit)
                cnt[i, j] = len(ok)
                if ok:
                    mx[i, j], mn[i, j] = ok[-1], ok[0]
                    inside = [t for t in targets if ok[0] - 1e-9 <= t <= ok[-1] + 1e-9]
                    holes[i, j] = len(inside) > len(ok)
        out[kind] = {"max": mx, "min": mn, "count": cnt, "holes": holes, "unconverged": loose}
    return out


def grid_weighted_cost(rows, kappas, levers, targets, fixed) -> np.ndarray:
    """``(len(kappas), len(levers))`` sum of :math:`J^*` over ``targets`` per cell (the
    co-design objective with equal weights; NaN where a target is missing)."""
    F = np.full((len(kappas), len(levers)), np.nan)
    for i, k in enumerate(kappas):
        for j, b in enumerate(levers):
            J = [r["J"] for r in rows if r["fixed_stiffness"] == fixed and np.isclose(r["kappa"], k)
                 and np.isclose(r["B"], b) and any(np.isclose(r["d_target"], t) for t in targets)
                 and r.get("status") not in FAILED and r["J"] is not None
                 and np.isfinite(r["J"])]      # a failed task's target is missing: NaN
            if len(J) == len(targets):
                F[i, j] = float(np.sum(J))
    return F


def codesign(kind: str, targets, max_iter: int, verbose=False) -> dict:
    """Co-design :math:`(\\kappa, B)` for the bars ``targets`` (equal weights), from the
    paper's values; the tasks are built as the sweep builds them (:func:`stiffopt.config.build`)."""
    from .codesign import solve_codesign
    from .config import build, validate
    from .problems import brachiation as bx
    cfg = validate({"task": {"N": N_STEPS, "fixed_stiffness": kind == "fixed"},
                    "temporal": {"optimize": True}})
    prob, temporal, u0 = build(cfg)
    data = [prob.data(params={**prob.params, "target": np.array([d, 0.0, 0.0, 0.0])})
            for d in targets]
    t0 = time.perf_counter()
    r = solve_codesign(prob, data, free_params=("act.kappa", "act.B"), param_bounds=BOUNDS,
                       u_init=u0, temporal=temporal, options=bx.SOLVER_OPTIONS,
                       max_iter=max_iter, verbose=verbose)
    errors = [bx.gripper_error(s.x[-1][-1], prob, d.params["target"])
              for s, d in zip(r.solutions, data)]
    return {"kappa": r.params["act.kappa"], "B": r.params["act.B"], "F": r.cost,
            "F_paper_design": r.history[0]["cost"], "J": r.costs.tolist(),
            "J_paper_design": r.history[0]["costs"], "final_errors_m": errors,
            "T": r.durations[:, -1].tolist(), "gradient": r.gradient, "success": r.success,
            "message": r.message, "evaluations": r.evaluations,
            "statuses": [s.status.name for s in r.solutions],
            "u2": [float(np.asarray(s.params["u2"])) for s in r.solutions]
            if kind == "fixed" else None, "seconds": time.perf_counter() - t0}


def run_design(out: Path, quick=False, workers=None, verbose=False) -> dict:
    """The whole study (module doc); sweep directories under ``out`` (resumable).

    Raises:
        ConfigError: ``workers`` not an integer >= 0 (before anything runs).
    """
    from .driver import bars_enabled
    from .sweep import check_run_args
    check_run_args(workers, None, None)
    s = QUICK if quick else FULL
    progress = bars_enabled()
    t0 = time.perf_counter()
    rows = _run_sweep(out, "range_sweep", {"fixed_stiffness": [False, True], "kappa": s["kappa"],
                                           "B": s["B"], "d_target": s["targets"]},
                      workers, progress)
    t_range = time.perf_counter() - t0
    cost_rows = _run_sweep(out, "cost_sweep", {"fixed_stiffness": [False, True],
                                               "kappa": s["cost_kappa"],
                                               "d_target": s["cost_targets"]},
                           workers, progress)
    t_cost = time.perf_counter() - t0 - t_range
    maps = reach_maps(rows, s["kappa"], s["B"], s["targets"])
    res = {"quick": quick, "tolerance_m": TOLERANCE, "N": N_STEPS, "d_start": 0.42,
           "grid": {k: s[k] for k in ("kappa", "B", "targets")}, "paper": PAPER,
           "tasks": len(rows) + len(cost_rows), "sweep_seconds": [t_range, t_cost],
           "task_statuses": _status_counts(list(rows) + list(cost_rows)),
           "workers": workers, "reach": {}, "cost_curves": {}, "codesign": {}}
    for kind in KINDS:
        m = maps[kind]
        res["reach"][kind] = {k: np.where(np.isnan(v), None, v).tolist()
                              if v.dtype.kind == "f" else v.tolist() for k, v in m.items()}
        fixed = kind == "fixed"
        res["cost_curves"][kind] = {
            str(k): sorted([(r["d_target"], r["J"], r["final_error_m"], r["status"])
                            for r in cost_rows if r["fixed_stiffness"] == fixed
                            and np.isclose(r["kappa"], k)]) for k in s["cost_kappa"]}
        cd = codesign(kind, s["codesign_targets"], s["max_iter"], verbose)
        F = grid_weighted_cost(rows, s["kappa"], s["B"], s["codesign_targets"], fixed)
        if np.any(np.isfinite(F)):
            i, j = np.unravel_index(np.nanargmin(F), F.shape)
            cd["grid_best"] = {"kappa": s["kappa"][i], "B": s["B"][j], "F": float(F[i, j])}
            cd["within_grid_neighbours"] = bool(
                s["kappa"][max(i - 1, 0)] <= cd["kappa"] <= s["kappa"][min(i + 1, len(F) - 1)]
                and s["B"][max(j - 1, 0)] <= cd["B"] <= s["B"][min(j + 1, F.shape[1] - 1)])
        res["codesign"][kind] = cd
    res["codesign_targets"] = s["codesign_targets"]
    res["seconds"] = time.perf_counter() - t0
    return {"results": res, "maps": maps}


# ------------------------------------------------------------------------------- figures
def _maps_of(res: dict) -> dict:
    """The arrays of :func:`reach_maps` from ``results.json``'s ``reach`` (None: NaN)."""
    return {kind: {k: np.array([[np.nan if x is None else x for x in r] for r in v])
                   for k, v in m.items()} for kind, m in res["reach"].items()}


def reach_figure(res: dict, maps: dict = None):
    """Heat maps of the farthest reachable bar (``maps`` default: from ``res``)."""
    import matplotlib.pyplot as plt
    maps = _maps_of(res) if maps is None else maps
    g = res["grid"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    for ax, kind in zip(axes, KINDS):
        m = maps[kind]
        im = ax.imshow(m["max"], origin="lower", cmap="viridis", vmin=min(g["targets"]),
                       vmax=max(g["targets"]), aspect="auto")
        ax.set_facecolor("0.8")
        for i in range(m["max"].shape[0]):
            for j in range(m["max"].shape[1]):
                txt = "none" if np.isnan(m["max"][i, j]) else \
                    f"{m['min'][i, j]:.3f}-\n{m['max'][i, j]:.3f}" + ("*" if m["holes"][i, j] else "") \
                    + ("~" if m.get("unconverged", np.zeros_like(m["holes"]))[i, j] else "")
                ax.text(j, i, txt, ha="center", va="center", fontsize=7,
                        color="w" if np.isnan(m["max"][i, j]) or m["max"][i, j] < np.mean(
                            g["targets"]) else "k")
        ax.set_xticks(range(len(g["B"])), [f"{b:.3f}" for b in g["B"]])
        ax.set_yticks(range(len(g["kappa"])), [f"{k:.0f}" for k in g["kappa"]])
        ax.set_xlabel("lever length B [m]")
        ax.set_ylabel("spring constant kappa [N/m]")
        cd = res["codesign"].get(kind)
        ax.set_title(f"{kind} stiffness: reachable bars [m]" + (
            f"\nco-design 0.40-0.60 m: kappa {cd['kappa']:.0f}, B {cd['B']:.4f}"
            + ("" if cd.get("success") else " (not successful)") if cd else ""),
            fontsize=9)
        if PAPER["kappa"] in g["kappa"] and PAPER["B"] in g["B"]:
            ax.add_patch(plt.Rectangle((g["B"].index(PAPER["B"]) - 0.5,
                                        g["kappa"].index(PAPER["kappa"]) - 0.5), 1, 1,
                                       fill=False, ec="r", lw=2))
    fig.colorbar(im, ax=axes, label="farthest reachable bar [m]")
    fig.suptitle(f"Reachable range from the bar at 0.42 m (gripper within {100 * TOLERANCE:.0f}"
                 f" cm; red: paper's design; *: gaps; ~: some solve not CONVERGED; grey: none)",
                 fontsize=10)
    return fig


def cost_figure(res: dict):
    """:math:`J^*` against the bar distance for the three spring constants."""
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True, sharey=True)
    for ax, kind in zip(axes, KINDS):
        for c, (k, pts) in zip(("C0", "C1", "C2"), res["cost_curves"][kind].items()):
            d = np.array([p[0] for p in pts])
            J = np.array([np.nan if p[1] is None else p[1] for p in pts], dtype=float)
            err = np.array([np.inf if p[2] is None else p[2] for p in pts], dtype=float)
            failed = np.array([p[3] in FAILED for p in pts]) | ~np.isfinite(J)
            ok = ~failed & (err <= TOLERANCE)
            ax.semilogy(d, J, "-", color=c, label=f"kappa = {float(k):.0f} N/m")
            ax.semilogy(d[ok], J[ok], "o", color=c, ms=4)
            ax.semilogy(d[~ok & ~failed], J[~ok & ~failed], "x", color=c, ms=6)
            # a solve that ended otherwise than CONVERGED: ringed (its J is not shown optimal)
            loose = ~failed & np.array([p[3] != "CONVERGED" for p in pts])
            ax.semilogy(d[loose], J[loose], "o", mfc="none", mec="k", ms=9, mew=1.0)
            if np.any(failed):      # no J to draw: marked on the axis, not left out
                ax.plot(d[failed], np.zeros(int(failed.sum())), "v", color=c, ms=7,
                        clip_on=False, transform=ax.get_xaxis_transform())
        ax.set_xlabel("bar distance d_target [m]")
        ax.set_title(f"{kind} stiffness (B = 0.03 m)", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("optimal cost J* (eq. 38)")
    axes[0].legend(fontsize=8, title="o reached, x missed (1 cm), v on the axis: solve failed;\n"
                   "ringed: solve not CONVERGED", title_fontsize=8)
    return fig


def rows_design(res: dict) -> list:
    """The report's rows (``results.json`` of :func:`reproduce_design`)."""
    counts = res.get("task_statuses")
    rows = [("tasks solved (sweeps)", "-", f"{res['tasks']}" + (
        " (" + ", ".join(f"{n} {k}" for k, n in counts.items()) + ")" if counts else ""),
             f"{res['sweep_seconds'][0] + res['sweep_seconds'][1]:.0f} s this run; a bar "
             f"is reachable within {res.get('tolerance_m', TOLERANCE):g} m whatever the "
             f"solve's status (not ERROR / NON_FINITE)")]
    g = res["grid"]
    for kind in KINDS:
        m = res["reach"][kind]
        i, j = g["kappa"].index(PAPER["kappa"]) if PAPER["kappa"] in g["kappa"] else None, \
            g["B"].index(PAPER["B"]) if PAPER["B"] in g["B"] else None
        if i is not None and j is not None:     # "none" where nothing was reached there
            reached = m["max"][i][j] is not None
            rows.append((f"reachable range at the paper's design, {kind} [m]",
                         "[0.39, 0.59]" if kind == "variable" else "[0.42, 0.52]",
                         f"[{m['min'][i][j]:.3f}, {m['max'][i][j]:.3f}]" if reached else
                         "none", "grid 0.025 m"))
        mx = np.array([[np.nan if v is None else v for v in r] for r in m["max"]])
        if np.any(np.isfinite(mx)):
            a, b = np.unravel_index(np.nanargmax(mx), mx.shape)
            rows.append((f"farthest reachable bar, {kind} [m]", "-", f"{mx[a, b]:.3f}",
                         f"kappa {g['kappa'][a]:.0f}, B {g['B'][b]:.3f}"))
        else:
            rows.append((f"farthest reachable bar, {kind} [m]", "-", "none", "no cell"))
    for kind in KINDS:
        cd = res["codesign"][kind]
        tg = res["codesign_targets"]
        rows += [(f"co-design {kind} ({tg[0]:.2f}-{tg[-1]:.2f} m): kappa [N/m], B [m]",
                  f"{PAPER['kappa']:.0f}, {PAPER['B']:.3f}", f"{cd['kappa']:.1f}, {cd['B']:.4f}",
                  f"{cd['evaluations']} evaluations, "
                  f"{'success' if cd.get('success') else 'not successful'}: {cd['message']}"),
                 (f"co-design {kind}: sum J*", f"{cd['F_paper_design']:.3f} (paper's design)",
                  f"{cd['F']:.3f}", "co-design saving " + _pct(cd["F"], cd["F_paper_design"])),
                 # np.max: a NaN error is shown (Python's max skips one not in first place)
                 (f"co-design {kind}: max final error [m]", "-",
                  f"{float(np.max(np.asarray(cd['final_errors_m'], float))):.4f}",
                  _statuses(cd.get("statuses", [])))]
        if "grid_best" in cd:
            gb = cd["grid_best"]
            rows.append((f"co-design {kind} vs grid best cell (kappa, B, sum J*)",
                         f"{gb['kappa']:.0f}, {gb['B']:.3f}, {gb['F']:.3f}",
                         f"{cd['kappa']:.0f}, {cd['B']:.4f}, {cd['F']:.3f}",
                         "within neighbours" if cd["within_grid_neighbours"] else "outside"))
    return rows


def _status_counts(rows) -> dict:
    """``{status: count}`` of sweep rows, CONVERGED first, then by count."""
    counts = {}
    for r in rows:
        k = str(r.get("status"))
        counts[k] = counts.get(k, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (kv[0] != "CONVERGED", -kv[1], kv[0])))


def _pct(a, b):
    return f"{100 * (a - b) / b:+.1f} %"


def _statuses(names) -> str:
    """``"4 of 5 CONVERGED, 1 MAX_ITERATIONS"``: the co-design's task solves at its result."""
    if not names:
        return ""
    counts = {n: names.count(n) for n in dict.fromkeys(names)}
    conv = counts.pop("CONVERGED", 0)
    return f"{conv} of {len(names)} CONVERGED" + "".join(f", {v} {k}" for k, v in counts.items())


def reproduce_design(out: Path, quick=False, verbose=False, workers=None):
    """Runner of ``stiffopt reproduce design`` (report registry)."""
    from . import plots
    from .io import versions, write_json
    out = Path(out)
    data = run_design(out, quick=quick, workers=workers, verbose=verbose)
    res = data["results"]
    write_json(out / "results.json", {**res, "versions": versions()})
    plots.save(reach_figure(res, data["maps"]), out / "reach_heatmaps.png")
    plots.save(cost_figure(res), out / "cost_vs_distance.png")
    return res, rows_design(res)


__all__ = ["run_design", "reproduce_design", "rows_design", "reach_maps", "codesign",
           "TOLERANCE"]
