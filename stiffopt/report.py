"""Run the paper's experiments, write their results and figures, and print paper vs ours.

``reproduce(name, out_dir)`` runs one experiment; ``reproduce("all", out_dir)`` runs every
available one and writes ``report.md`` with one table of every paper number beside ours.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import plots
from .experiments import swing
from .io import save_solution, versions, write_json

EXPERIMENTS = ("swing", "stiffness", "range", "hopping")


def _rel(ours, paper):
    return f"{100.0 * (ours - paper) / paper:+.1f} %"


def table(rows, headers=("quantity", "paper", "stiffopt", "difference")) -> str:
    """A Markdown table; rows are tuples of strings."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def reproduce_swing(out: Path, quick=False, verbose=False):
    data = swing.run_swing(quick=quick, verbose=verbose)
    res = data["results"]
    save_solution(out, data["solution"])
    write_json(out / "results.json", {**res, "versions": versions()})
    plots.save(plots.swing_figure(data), out / "fig3_swing.png")
    plots.save(plots.cost_curve_figure(res), out / "cost_vs_T.png")
    p = data["problem"].params
    plots.swing_animation(data["solution"].x[0], p["robot"], [-0.42, 0.0, 0.46],
                          out / "swing.gif", title=f"optimal swing, T = {res['T_opt']:.3f} s")
    rows = [("T* [s]", res["paper"]["T_opt"], f"{res['T_opt']:.4f}",
             _rel(res["T_opt"], res["paper"]["T_opt"])),
            ("J*", res["paper"]["J_opt"], f"{res['J_opt']:.4f}",
             _rel(res["J_opt"], res["paper"]["J_opt"])),
            ("final gripper error [m]", "-", f"{res['final_error_m']:.4f}", ""),
            ("replayed open-loop error [m]", "-", f"{res['replay_error_m']:.4f}", ""),
            ("replayed feedback error [m]", "-", f"{res['replay_feedback_error_m']:.4f}", ""),
            ("replayed cost", "-", f"{res['replay_cost']:.4f}",
             _rel(res["replay_cost"], res["J_opt"]) + " vs discrete"),
            ("argmin of fixed-T sweep [s]", "-", f"{res['dense_T_argmin']:.2f}", "")]
    return res, rows


def reproduce_stiffness(out: Path, quick=False, verbose=False):
    data = swing.run_stiffness(quick=quick, verbose=verbose)
    res = data["results"]
    save_solution(out, data["variable"], name="variable")
    save_solution(out, data["fixed"], name="fixed")
    write_json(out / "results.json", {**res, "versions": versions()})
    plots.save(plots.stiffness_figure(data), out / "variable_vs_fixed.png")
    rows = [("J variable", res["paper"]["J_variable"], f"{res['J_variable']:.4f}",
             _rel(res["J_variable"], res["paper"]["J_variable"])),
            ("J fixed", res["paper"]["J_fixed"], f"{res['J_fixed']:.4f}",
             _rel(res["J_fixed"], res["paper"]["J_fixed"])),
            ("u2 fixed [rad]", "-", f"{res['u2_fixed']:.4f}", ""),
            ("T variable / fixed [s]", "-", f"{res['T_variable']:.4f} / {res['T_fixed']:.4f}", "")]
    return res, rows


def reproduce_range(out: Path, quick=False, verbose=False):
    data = swing.run_range(quick=quick)
    res = data["results"]
    write_json(out / "results.json", {**res, "versions": versions()})
    plots.save(plots.range_figure(res), out / "reachable_range.png")
    fmt = lambda r: "none" if r is None else f"[{r[0]:.2f}, {r[1]:.2f}]"  # noqa: E731
    rows = [("range, variable stiffness [m]", fmt(res["paper"]["variable"]),
             fmt(res["variable"]), ""),
            ("range, fixed stiffness [m]", fmt(res["paper"]["fixed"]), fmt(res["fixed"]), "")]
    return res, rows


def reproduce_hopping(out: Path, quick=False, verbose=False):
    from .experiments import hopping
    data = hopping.run_hopping(quick=quick, verbose=verbose)
    res = data["results"]
    save_solution(out, data["complete"], name="complete")
    save_solution(out, data["individual"], name="individual")
    write_json(out / "results.json", {**res, "versions": versions()})
    plots.save(plots.hopping_figure(data["push"], hopping.PUSHES,
                                    title="(complete-cycle controller, pushes shaded)"),
               out / "fig10_hopping_push.png")
    plots.save(plots.cycles_figure(data["sims"]), out / "cycles.png")
    plots.hopping_animation(data["push"], out / "hopping.gif")
    if "robustness" in res:
        plots.save(plots.robustness_figure(res["robustness"]), out / "robustness_map.png")
    pp = res["paper"]
    rows = [("T1 [s]", pp["T1"], f"{res['T1']:.4f}", _rel(res["T1"], pp["T1"])),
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
            ("push +150 N at 1 s, -250 N at 2 s", "recovered",
             "recovered" if res["push_recovered"] else "fell", "")]
    return res, rows


RUNNERS = {"swing": reproduce_swing, "stiffness": reproduce_stiffness, "range": reproduce_range,
           "hopping": reproduce_hopping}


def reproduce(name: str, out_dir, quick=False, verbose=False, echo=print):
    """Run experiment ``name`` (or ``"all"``), write results under ``out_dir``."""
    out = Path(out_dir)
    names = EXPERIMENTS if name == "all" else (name,)
    sections = []
    for nm in names:
        sub = out / nm if name == "all" else out
        t0 = time.perf_counter()
        res, rows = RUNNERS[nm](sub, quick=quick, verbose=verbose)
        elapsed = time.perf_counter() - t0
        text = table(rows)
        echo(f"\n== {nm} ({elapsed:.0f} s, results in {sub}) ==\n{text}")
        sections.append((nm, sub, text, elapsed))
    if name == "all":
        write_report(out, sections, quick)
    return sections


def write_report(out: Path, sections, quick):
    lines = ["# stiffopt: paper vs ours", "",
             "Nakanishi, Radulescu, Braun & Vijayakumar, *Spatio-temporal stiffness optimization "
             "with switching dynamics*, Autonomous Robots 41 (2017).", "",
             f"Settings: {'quick' if quick else 'full'} run; versions {versions()}.", ""]
    for nm, sub, text, elapsed in sections:
        lines += [f"## {nm}", "", f"Wall time {elapsed:.0f} s.", "", text, ""]
        for png in sorted(Path(sub).glob("*.png")) + sorted(Path(sub).glob("*.gif")):
            lines += [f"![{png.stem}]({png.relative_to(out)})", ""]
    (out / "report.md").write_text("\n".join(lines))
    _html(out, "\n".join(lines))


def _html(out: Path, md: str):
    import base64
    import html
    body = []
    for line in md.splitlines():
        if line.startswith("!["):
            src = line[line.index("(") + 1:-1]
            mime = "image/gif" if src.endswith(".gif") else "image/png"
            b64 = base64.b64encode((out / src).read_bytes()).decode()
            body.append(f'<img src="data:{mime};base64,{b64}" style="max-width:100%">')
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("|"):
            if set(line) <= set("|-"):
                continue
            cells = [html.escape(c.strip()) for c in line.strip("|").split("|")]
            body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        else:
            body.append(f"<p>{html.escape(line)}</p>")
    text = "\n".join(body).replace("</p>\n<tr>", "</p>\n<table border=1>\n<tr>")
    text = text.replace("</tr>\n<p>", "</tr>\n</table>\n<p>")
    (out / "report.html").write_text(f"<html><body>{text}</body></html>")


def headline(res_swing) -> str:
    return table([("T*", 0.806, f"{res_swing['T_opt']:.3f}", ""),
                  ("J*", 2.979, f"{res_swing['J_opt']:.3f}", "")])


__all__ = ["reproduce", "EXPERIMENTS", "table", "np"]
