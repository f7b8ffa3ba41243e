"""Run the paper's experiments, write their results and figures, and print paper vs ours.

``reproduce(name, out_dir)`` runs one experiment; ``reproduce("all", out_dir)`` runs every
available one and writes ``report.md`` with one table of every paper number beside ours.
"""
from __future__ import annotations

import time
from pathlib import Path

from . import plots
from .config import write_task
from .errors import InputError
from .io import atomic_write, check_writable, save_solution, versions, write_json
from .report_rows import (CALIBRATE_HEADERS, ROBUSTNESS_HEADERS, rows_calibrate,
                          rows_robustness)

EXPERIMENTS = ("swing", "stiffness", "range", "multiswing", "hopping", "calibrate", "design")
TAKES_WORKERS = ("design",)
"""Runners that take ``workers`` (their tasks go through :mod:`stiffopt.sweep` on Dask)."""


def _rel(ours, paper):
    return f"{100.0 * (ours - paper) / paper:+.1f} %"


def table(rows, headers=("quantity", "paper", "stiffopt", "difference")) -> str:
    """A Markdown table; rows are tuples of strings."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _write_results(out: Path, res: dict, data=None, solutions=()):
    """Save the solutions ``data[name]`` (``name`` in ``solutions``) and ``results.json``."""
    for nm in solutions:
        save_solution(out, data[nm], name=nm)
    write_json(out / "results.json", {**res, "versions": versions()})


def reproduce_swing(out: Path, quick=False, verbose=False):
    from .experiments import swing
    data = swing.run_swing(quick=quick, verbose=verbose)
    res = data["results"]
    save_solution(out, data["solution"])
    write_task(out / "task.toml", swing_task(res["settings"]))
    _write_results(out, res)
    plots.save(plots.swing_figure(data), out / "fig3_swing.png")
    plots.save(plots.cost_curve_figure(res), out / "cost_vs_T.png")
    p = data["problem"].params
    plots.swing_animation(data["solution"].x[0], p["robot"], [-0.42, 0.0, 0.46],
                          out / "swing.gif", title=f"optimal swing, T = {res['T_f']:.3f} s")
    return res, rows_swing(res)


def swing_task(settings: dict) -> dict:
    """The ``task.toml`` content (see :mod:`stiffopt.config`) that rebuilds the swing
    experiment's problem, so that ``stiffopt simulate DIR`` can replay its solution."""
    cfg = {"task": {"kind": "brachiation", "d_start": float(settings["d_start"]),
                    "d_target": float(settings["d_target"]), "T": float(settings["T_nominal"]),
                    "N": int(settings["N"]), "integrator": settings["integrator"]},
           "cost": {"QT": [float(v) for v in settings["QT"]],
                    "R1": [float(v) for v in settings["R1"]], "R2": float(settings["R2"])}}
    return cfg


def rows_swing(res):
    return [("T* [s]", res["paper"]["T_f"], f"{res['T_f']:.4f}",
             _rel(res["T_f"], res["paper"]["T_f"])),
            ("J*", res["paper"]["J"], f"{res['J']:.4f}",
             _rel(res["J"], res["paper"]["J"])),
            ("final gripper error [m]", "-", f"{res['final_error_m']:.4f}", ""),
            ("replayed open-loop error [m]", "-", f"{res['replay_error_m']:.4f}", ""),
            ("replayed feedback error [m]", "-", f"{res['replay_feedback_error_m']:.4f}", ""),
            ("replayed cost", "-", f"{res['replay_cost']:.4f}",
             _rel(res["replay_cost"], res["J"]) + " vs discrete"),
            ("argmin of fixed-T sweep [s]", "-", f"{res['dense_T_argmin']:.2f}", ""),
            ] + _status_row("solve status", res.get("status"))


def _status_row(label, *statuses) -> list:
    """A row naming the solves' statuses beside the figures they gave (none where the
    results predate the status being saved): a figure of a failed solve is read as one."""
    if not statuses or any(v is None for v in statuses):
        return []
    return [(label, "-", " / ".join(statuses),
             "" if all(v == "CONVERGED" for v in statuses) else "not all CONVERGED")]


def reproduce_stiffness(out: Path, quick=False, verbose=False):
    from .experiments import swing
    data = swing.run_stiffness(quick=quick, verbose=verbose)
    res = data["results"]
    res["quick"] = quick     # a quick run's J is not the full one's
    _write_results(out, res, data, ("variable", "fixed"))
    plots.save(plots.stiffness_figure(data), out / "variable_vs_fixed.png")
    return res, rows_stiffness(res)


def rows_stiffness(res):
    return [("J variable", res["paper"]["J_variable"], f"{res['J_variable']:.4f}",
             _rel(res["J_variable"], res["paper"]["J_variable"])),
            ("J fixed", res["paper"]["J_fixed"], f"{res['J_fixed']:.4f}",
             _rel(res["J_fixed"], res["paper"]["J_fixed"])),
            ("u2 fixed [rad]", "-", f"{res['u2_fixed']:.4f}", ""),
            ("T variable / fixed [s]", "-", f"{res['T_variable']:.4f} / {res['T_fixed']:.4f}", ""),
            ] + _status_row("solve status variable / fixed", res.get("status_variable"),
                            res.get("status_fixed"))


def reproduce_range(out: Path, quick=False, verbose=False):
    from .experiments import swing
    data = swing.run_range(quick=quick)
    res = data["results"]
    _write_results(out, res)
    plots.save(plots.range_figure(res), out / "reachable_range.png")
    return res, rows_range(res)


def rows_range(res):
    fmt = lambda r: "none" if r is None else f"[{r[0]:.2f}, {r[1]:.2f}]"  # noqa: E731
    return [("range, variable stiffness [m]", fmt(res["paper"]["variable"]),
             fmt(res["variable"]), ""),
            ("range, fixed stiffness [m]", fmt(res["paper"]["fixed"]), fmt(res["fixed"]), "")] + [
            (f"solves not CONVERGED, {kind} stiffness", "-",
             ", ".join(f"{d:.2f}" for d in res.get(f"not_converged_{kind}", [])) or "none",
             "targets [m]; their status in the rows below")
            for kind in ("variable", "fixed") if f"not_converged_{kind}" in res] + [
            (f"final error at d_target = {t['d_target']:.2f} m, variable / fixed [m]", "-",
             f"{t['variable_error_m']:.4f} / {t['fixed_error_m']:.4f}",
             f"T = {t['variable_T']:.3f} / {t['fixed_T']:.3f} s" + _range_statuses(t))
            for t in res["targets"]]


def _range_statuses(t) -> str:
    """``"; STATUS / STATUS"`` of a range row whose solves did not both converge."""
    v, f = t.get("variable_status"), t.get("fixed_status")
    return "" if v is None or (v == f == "CONVERGED") else f"; {v} / {f}"


def reproduce_hopping(out: Path, quick=False, verbose=False):
    from . import plots_hopping as ph
    from .experiments import hopping
    data = hopping.run_hopping(quick=quick, verbose=verbose)
    res = data["results"]
    res["quick"] = quick     # a quick run's J is not the full one's
    _write_results(out, res, data, ("complete", "individual"))
    plots.save(ph.hopping_figure(data["push"], hopping.PUSHES,
                                 title="(complete-cycle controller, pushes shaded)"),
               out / "fig10_hopping_push.png")
    plots.save(ph.cycles_figure(data["sims"]), out / "cycles.png")
    ph.hopping_animation(data["push"], out / "hopping.gif")
    if "robustness" in res:
        plots.save(ph.robustness_figure(res["robustness"]), out / "robustness_map.png")
    return res, rows_hopping(res)


def rows_hopping(res):
    pp = res["paper"]
    return [("T1 [s]", pp["T1"], f"{res['T1']:.4f}", _rel(res["T1"], pp["T1"])),
            ("T_f [s]", pp["T_f"], f"{res['T_f']:.4f}", _rel(res["T_f"], pp["T_f"])),
            ("J complete (our weights)", pp["J_complete"], f"{res['J_complete']:.4f}",
             "weights differ"),
            ("J individual (our weights)", pp["J_individual"], f"{res['J_individual']:.4f}",
             "weights differ"),
            ("T1 / stance, individual [s]", f"{pp['T1_ind']} / {pp['T_stance_ind']}",
             f"{res['T1_individual']:.4f} / {res['T_stance_individual']:.4f}", ""),
            (f"hops in {res['horizon_s']:.0f} s, complete", "stable",
             f"{res['cycles_complete']}{' (fell)' if res['complete_failed'] else ''}", ""),
            (f"hops in {res['horizon_s']:.0f} s, individual", "fell after 25",
             f"{res['cycles_individual']}{' (fell)' if res['individual_failed'] else ''}", ""),
            (f"hops in {res['horizon_s']:.0f} s, individual at the complete durations", "-",
             f"{res['cycles_individual_fixed_durations']}"
             f"{' (fell)' if res['individual_fixed_durations_failed'] else ''}",
             f"J = {res['J_individual_fixed_durations']:.3f}"),
            ("push +150 N at 1 s, -250 N at 2 s: no fall in 6 s", "recovered",
             "no fall" if res["push_recovered"] else "fell", ""),
            ("same: periodic gait resumed (last 3 lift-offs within "
             f"{res.get('push_gait_tolerance', 0.02)} of the periodic one)", "-",
             {True: "yes", False: "no", None: "not measured"}[res.get("push_gait_resumed")], ""),
            ] + _status_row("solve status complete / individual",
                            *(res.get(k, {}).get("status") for k in ("complete", "individual")))


def reproduce(name: str, out_dir, quick=False, verbose=False, echo=print, reanalyze=False,
              workers=None):
    """Run experiment ``name`` (or ``"all"``), write results under ``out_dir``.

    ``workers`` (``design`` only): Dask worker processes of its sweeps (``0``: in-process,
    ``None``: one per core).

    ``reanalyze`` (multiswing only): no optimization; re-run the simulations and the
    mismatch study on the solutions already saved in ``out_dir``.
    """
    if workers is not None and name not in TAKES_WORKERS + ("all",):
        raise InputError(f"--workers: only for {', '.join(TAKES_WORKERS)} (or all), received "
                         f"experiment {name!r}")
    if workers is not None:
        from .sweep import check_run_args
        check_run_args(workers, None, None)
    if reanalyze and name != "multiswing":     # before the folder is made
        raise InputError(f"--reanalyze: only for multiswing, received {name!r}")
    out = check_writable(out_dir)
    if reanalyze:
        t0 = time.perf_counter()
        res, rows = reanalyze_multiswing(out)
        echo(f"\n== multiswing, re-analyzed ({time.perf_counter() - t0:.0f} s, results in "
             f"{out}) ==\n{table(rows)}")
        return [("multiswing", out, table(rows), time.perf_counter() - t0)]
    names = EXPERIMENTS if name == "all" else (name,)
    sections = []
    for nm in names:
        sub = out / nm if name == "all" else out
        t0 = time.perf_counter()
        kw = {"workers": workers} if nm in TAKES_WORKERS else {}
        res, rows = RUNNERS[nm](sub, quick=quick, verbose=verbose, **kw)
        elapsed = time.perf_counter() - t0
        text = table(rows, *HEADERS.get(nm, ()))
        echo(f"\n== {nm} ({elapsed:.0f} s, results in {sub}) ==\n{text}")
        sections.append((nm, sub, text, elapsed))
    if name == "all":
        write_report(out, sections, quick)
    return sections


def reproduce_multiswing(out: Path, quick=False, verbose=False):
    from .experiments import multiswing as ms
    data = ms.run_multiswing(quick=quick, verbose=verbose)
    res = data["results"]
    _write_results(out, res, data, ("full", "multi", "sequential"))
    plots.save(plots.multiswing_figure(data, ms.D_BARS), out / "fig5_multiswing.png")
    plots.multiswing_animation(data, ms.D_BARS, out / "multiswing.gif")
    plots.save(plots.mismatch_figure(res["robustness"], data["robustness_raw"]),
               out / "multiswing_mismatch.png")
    return res, rows_multiswing(res)


def reanalyze_multiswing(out: Path):
    """Simulations and mismatch study again, on the solutions saved by a multiswing run."""
    import json

    from .experiments import multiswing as ms
    from .io import load
    f = out / "results.json"
    if not f.exists():
        raise InputError(f"{f}: no multiswing results here: run `stiffopt reproduce multiswing "
                         f"--out {out}` first")
    res = json.loads(f.read_text())
    if not isinstance(res, dict) or not {"dt", "w_q"} <= res.keys():
        raise InputError(f"{f}: not the results of a multiswing run (no 'dt' and 'w_q'; "
                         f"another experiment's folder?)")
    quick = res["dt"] > 0.0075
    mp = ms.multiswing_problem(dt=res["dt"], w_q=res["w_q"])
    full = load(out, "full")
    full.params = mp.params
    res["state_triggered"], res["robustness"], raw = ms.analyze(mp, full, quick)
    res["reanalyzed_with"] = versions()
    write_json(f, res)
    plots.save(plots.mismatch_figure(res["robustness"], raw), out / "multiswing_mismatch.png")
    return res, rows_multiswing(res)


def rows_multiswing(res):
    pp, ft = res["paper"], res["fixed_times"]
    e = res["grasp_errors_m"]
    rows = [("T1, T2 [s]", f"{pp['T_switch'][0]}, {pp['T_switch'][1]}",
             f"{res['T_switch'][0]:.3f}, {res['T_switch'][1]:.3f}", ""),
            ("Tf [s]", pp["T_f"], f"{res['T_f']:.3f}", _rel(res["T_f"], pp["T_f"])),
            ("J (temporal)", pp["J"], _j(res), _rel(res["J"], pp["J"])),
            ("grasp errors, temporal [m]", "-", ", ".join(f"{v:.4f}" for v in e), ""),
            ("fixed times: J sequential", pp["sequential"]["J"], _j(ft["sequential"]),
             _rel(ft["sequential"]["J"], pp["sequential"]["J"])),
            ("fixed times: final error sequential [m]", pp["sequential"]["final_error_m"],
             f"{ft['sequential']['final_error_m']:.4f}", ""),
            ("fixed times: J multi-phase", pp["multiphase"]["J"], _j(ft["multiphase"]),
             _rel(ft["multiphase"]["J"], pp["multiphase"]["J"])),
            ("fixed times: final / max error multi-phase [m]",
             f"{pp['multiphase']['final_error_m']} / {pp['multiphase']['max_error_m']}",
             f"{ft['multiphase']['final_error_m']:.4f} / {ft['multiphase']['max_error_m']:.4f}", ""),
            ("replayed grasp errors, feedback [m]", "-",
             ", ".join(f"{v:.4f}" for v in res["replay_feedback_errors_m"]), "")]
    what = {"closest": "hand closes at the closest approach within 1 cm",
            "reach": "hand closes as soon as the bar is within 1 cm"}
    for mode, st in res.get("state_triggered", {}).items():
        rows.append((f"state-triggered grasps, feedback law ({what.get(mode, mode)})", "-",
                     "; ".join(f"bar {g['bar']}: " + (
                         f"t {g['t']:.3f} s (plan {g['t_planned']:.3f}), {1e3 * g['error_m']:.1f} mm"
                         if g["grasped"] else "missed") for g in st["grasps"]), ""))
    for r in res.get("robustness", {}).get("rows", []):
        if r["perturbation"] == "nominal":
            # shown, not skipped: the batched rollouts' nominal robot can disagree with the
            # event-based state-triggered run above (a quick run: 0 of 3 bars against 3)
            rows.append((f"nominal robot, {r['controller']}: success (batched rollouts)", "-",
                         f"{100 * r['success_rate']:.0f} % (per grasp "
                         + ", ".join(f"{100 * v:.0f}" for v in r["grasp_success_rates"])
                         + " %)", "fixed-step RK4 of the plan's grid; the event-based run "
                         "above integrates adaptively"))
            continue
        if r["controller"] == "open loop" and r["size"] not in (0.01, 10.0):
            continue
        unit = " %" if r["perturbation"] == "parameters" else " ms"
        size = 100 * r["size"] if r["perturbation"] == "parameters" else r["size"]
        rows.append((f"mismatch +-{size:g}{unit} {r['perturbation']}, {r['controller']}: success",
                     "-", f"{100 * r['success_rate']:.0f} % (per grasp "
                     + ", ".join(f"{100 * v:.0f}" for v in r["grasp_success_rates"]) + " %)", ""))
    for w in res.get("penalty_weights", []):
        own = f"; own chain {_j(w['own_chain'], 'J_fixed_times')}" if "own_chain" in w else ""
        rows.append((f"fixed times, w_q = {w['w_q']:g}: J multi-phase", "-",
                     _j(w, "J_fixed_times") + own, ""))
    if "start" in res:
        rows.append(("temporal result: start of the solve kept", "-", res["start"], ""))
    for name, t in res.get("temporal_starts", {}).items():
        rows.append((f"temporal, start {name}: T1, Tf, J (outer iterations, status)", "-",
                     f"{t['T_switch'][0]:.3f}, {t['T_f']:.3f}, {t['J']:.3f} "
                     f"({t['outer_iterations']}, {t['status']})", ""))
    for s in res.get("other_starts", []):
        rows.append((f"temporal from T1 = {s['T1_start']} s (dt {1e3 * s['dt']:g} ms): T1, Tf, J",
                     "-", f"{s['T_switch'][0]:.3f}, {s['T_f']:.3f}, {_j(s)}", ""))
    return rows


def _j(d, key="J"):
    """``J (STATUS)`` of a result dict (results without a status: ``J`` alone)."""
    return f"{d[key]:.3f}" + (f" ({d['status']})" if "status" in d else "")


def reproduce_calibrate(out: Path, quick=False, verbose=False):
    from .experiments.calibration import run_calibration
    res = run_calibration(out, quick=quick, verbose=verbose)
    _write_results(out, res)
    return res, rows_calibrate(res)




def reproduce_design(out: Path, quick=False, verbose=False, workers=None):
    from .design_study import reproduce_design as run
    return run(out, quick=quick, verbose=verbose, workers=workers)


def rows_design(res):
    from .design_study import rows_design as rows
    return rows(res)


ROWS = {"swing": rows_swing, "stiffness": rows_stiffness, "range": rows_range,
        "hopping": rows_hopping, "multiswing": rows_multiswing, "calibrate": rows_calibrate,
        "robustness": rows_robustness, "design": rows_design}
"""Experiment name -> ``rows(results) -> table rows`` (of :func:`reproduce` and :func:`collect`)."""
HEADERS = {"calibrate": (CALIBRATE_HEADERS,), "robustness": (ROBUSTNESS_HEADERS,)}
"""Column headers of the tables that are not paper vs ours (default of :func:`table`)."""


def collect(root, dest, names=EXPERIMENTS, note=""):
    """Build ``dest/report.md`` (and .html) from results already written under ``root/NAME``,
    copying their figures to ``dest/figures/NAME`` (replacing what an earlier call copied
    there); experiments not run are listed."""
    import json
    import shutil
    root, dest = Path(root), Path(dest)
    sections, missing = [], []
    for nm in names:
        f = root / nm / "results.json"
        if not f.exists():
            missing.append(nm)
            continue
        res = json.loads(f.read_text())
        fig_dir = dest / "figures" / nm
        if fig_dir.is_dir():        # an earlier collect's figures are not this run's
            shutil.rmtree(fig_dir)
        fig_dir.mkdir(parents=True, exist_ok=True)
        for img in list((root / nm).glob("*.png")) + list((root / nm).glob("*.gif")):
            shutil.copy(img, fig_dir / img.name)
        sections.append((nm, fig_dir, table(ROWS[nm](res), *HEADERS.get(nm, ())), None))
    write_report(dest, sections, quick=None, missing=missing, note=note)


def write_report(out: Path, sections, quick, missing=(), note=""):
    lines = ["# stiffopt: paper vs ours", "",
             "Nakanishi, Radulescu, Braun & Vijayakumar, *Spatio-temporal stiffness optimization "
             "with switching dynamics*, Autonomous Robots 41 (2017).", "",
             (f"Settings: {'quick' if quick else 'full'} run; " if quick is not None else "")
             + f"versions {versions()}.", ""]
    if note:
        lines += [note, ""]
    for nm, sub, text, elapsed in sections:
        lines += [f"## {nm}", ""]
        if elapsed is not None:
            lines += [f"Wall time {elapsed:.0f} s.", ""]
        lines += [text, ""]
        for png in sorted(Path(sub).glob("*.png")) + sorted(Path(sub).glob("*.gif")):
            lines += [f"![{png.stem}]({png.relative_to(out)})", ""]
    if missing:
        lines += ["## Not run for this report", "", ", ".join(missing), ""]
    atomic_write(out / "report.md", "\n".join(lines))
    from .htmlreport import write as write_html
    write_html(out, "\n".join(lines))


def reproduce_robustness(out: Path, quick=False, verbose=False, res=None, note=""):
    """Issue 16: open loop, time-indexed feedback and MPC on mismatched robots (``res``:
    results of :func:`~stiffopt.experiments.robustness.run_robustness` already computed;
    ``note``: a paragraph for the report's head)."""
    from . import robustness_plots as rp
    from .experiments.robustness import run_robustness
    if res is None:
        res = run_robustness(quick=quick, progress=print if verbose else None)
    res = dict(res)
    replans = res.pop("_replans")
    studies = [k for k in ("multiswing", "hopping", "single_swing") if k in res]
    res["replan_ms_by_study"] = {k: res[k]["replan_ms"] for k in studies}
    _write_results(out, res)
    figures = {"multiswing": (rp.multiswing_figure, "multiswing_success.png"),
               "hopping": (rp.hopping_figure, "hopping_robustness.png"),
               "single_swing": (rp.single_swing_figure, "single_swing_success.png")}
    for k in studies:
        plots.save(figures[k][0](res[k]), out / figures[k][1])
    plots.save(rp.replan_figure(replans), out / "replan_times.png")
    rows = rows_robustness(res)
    write_report(out, [("robustness", out, table(rows, ROBUSTNESS_HEADERS), res["wall_s"])],
                 quick, note=note)
    return res, rows




RUNNERS = {"swing": reproduce_swing, "stiffness": reproduce_stiffness, "range": reproduce_range,
           "hopping": reproduce_hopping, "multiswing": reproduce_multiswing,
           "calibrate": reproduce_calibrate, "robustness": reproduce_robustness,
           "design": reproduce_design}
"""The registry of :func:`reproduce`: experiment name -> runner ``(out, quick, verbose) ->
(results, table rows)``."""

__all__ = ["reproduce", "collect", "EXPERIMENTS", "table"]
