"""Table rows of the calibration (issue 18) and robustness (issue 16) reports: each turns an
experiment's results dict (``results.json``) into ``(quantity, paper or target, ours,
note)`` rows. :mod:`stiffopt.report` names them in its ``ROWS`` registry and reads no
experiment module at import time.
"""
from __future__ import annotations

def rows_calibrate(res):
    """Paper, ours and fitted weights side by side (issue 18); the ``difference`` column
    holds the fitted figure and the solve status behind it."""
    h, m = res["hopping"], res["multiswing"]
    ho, mo = h["ours"], m["ours"]
    f4 = lambda v: f"{v:.4f}"  # noqa: E731
    rows = []
    for k, lab in (("T1", "hopping T1 [s]"), ("T_f", "hopping T_f [s]"), ("J", "hopping J"),
                   ("T1_ind", "hopping T1, individual [s]"),
                   ("T_stance_ind", "hopping stance, individual [s]"),
                   ("J_ind", "hopping J, individual")):
        rows.append((lab, h["paper"][{"J": "J_complete", "J_ind": "J_individual"}.get(k, k)],
                     f4(ho[k]), f"{f4(h[k])} ({h['statuses'][k]})"))
    hops = lambda r, c: f"{r['cycles_' + c]}{' (fell)' if r[c + '_failed'] else ''}"  # noqa
    rows += [(f"hops in {h['horizon_s']:.0f} s, complete", "stable", hops(ho, "complete"),
              hops(h, "complete")),
             (f"hops in {h['horizon_s']:.0f} s, individual", "fell after 25",
              hops(ho, "individual"), hops(h, "individual"))]
    rows += [(f"hopping weight {k}", "-", f"{h['weights_ours'][k]:.4g}", f"{v:.4g}")
             for k, v in h["weights"].items()]
    pp = m["paper"]
    for k, paper in (("J_sequential", pp["sequential"]["J"]),
                     ("J_multiphase", pp["multiphase"]["J"]),
                     ("final_error_sequential_m", pp["sequential"]["final_error_m"]),
                     ("final_error_multiphase_m", pp["multiphase"]["final_error_m"])):
        rows.append((f"multi-swing fixed times: {k}", paper, f4(mo[k]),
                     f"{f4(m[k])} ({m['statuses'][k]})"))
    rows += [("multi-swing temporal: T1, T2, Tf [s]",
              f"{pp['T_switch'][0]}, {pp['T_switch'][1]}, {pp['T_f']}", "see multiswing",
              ", ".join(f"{v:.3f}" for v in m["T_switch"] + [m["T_f"]])),
             ("multi-swing temporal: J", pp["J"], "see multiswing",
              f"{m['J_temporal']:.3f} ({m['temporal_status']}, inner "
              f"{m['temporal_inner_status']})"),
             ("multi-swing weight w_q", "-", f"{m['weights_ours']['w_q']:g}",
              f"{m['weights']['w_q']:.4g}")]
    for g in m.get("grid_dt_reported", []):
        f = g["figures"]
        rows.append((f"multi-swing dt {1e3 * m['dt_reported']:g} ms, w_q = {g['w_q']:.4g}: J seq / "
                     "multi, final errors seq / multi [m]", "-", "-",
                     f"{f['J_sequential']:.2f} / {f['J_multiphase']:.2f}, "
                     f"{f['final_error_sequential_m']:.4f} / {f['final_error_multiphase_m']:.4f}"
                     f" (cost {g['cost']:.3g}; {_all_converged(g['statuses'])})"))
    for nm, fit in (("hopping", h["fit"]),
                    (f"multi-swing (dt {1e3 * m['dt_reported']:g} ms)", m["fit"])):
        rows.append((f"{nm} fit: cost (start), singular values", "-",
                     f"{fit['start_cost']:.4g}",
                     f"{fit['cost']:.4g}; " + ", ".join(f"{v:.3g}" for v in
                                                      fit["singular_values"])))
    return rows


def _all_converged(statuses):
    return "CONVERGED" if set(statuses.values()) == {"CONVERGED"} else "not all converged"


CALIBRATE_HEADERS = ("quantity", "paper", "ours", "fitted weights")


ROBUSTNESS_HEADERS = ("quantity", "target (issue 16)", "measured", "note")


def rows_robustness(res):
    r = res["replan_ms"]
    pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"  # noqa: E731
    rows = []
    if "multiswing" in res:
        rows += _rows_multiswing_mpc(res["multiswing"], pct)
    if "hopping" in res:
        rows += _rows_hopping_mpc(res["hopping"])
    if "single_swing" in res:
        s = res["single_swing"]
        rows.append((f"single swing +-{100 * s['mismatch']:g} %: open loop / feedback / "
                     "feedback (event-based) / MPC / MPC delayed", "-", " / ".join(
                         pct(s.get(k)) for k in ("open_loop", "feedback", "feedback_event",
                                                 "mpc", "mpc_delayed")),
                     f"{s['samples']} batched / {s['mpc_samples']} event-based samples"))
    rows.append(("study sizes run", "issue: 200 MPC samples / level, 40 pushes, 1000 hops",
                 _sizes(res), "results.json settings"))
    for name, t in [("all", r)] + sorted(res["replan_ms_by_study"].items()):
        if t["count"]:
            # the CPU time too where recorded: on a shared CPU the wall time measures the
            # other processes' load (the delayed controllers wait for the CPU time)
            cpu = (f"; CPU {t['cpu_median']:.0f} / {t['cpu_p95']:.0f} / {t['cpu_max']:.0f}"
                   if t.get("cpu_median") is not None else "")
            rows.append((f"re-plan time, {name} [ms]: median / p95 / max", "<= 50 median",
                         f"wall {t['median']:.0f} / {t['p95']:.0f} / {t['max']:.0f}{cpu}",
                         f"{t['count']} re-plans, {100 * t['budget_exhausted']:.0f} % cut by "
                         "the budget" + _kept_note(res, name)))
    return rows


def _kept_note(res, name):
    """Where some studies were kept from an earlier run (``robustness.keep``): what the
    re-plan row ``name`` ("all" or a study) pools."""
    kept = res.get("kept_from", {}).get("studies", ())
    if not kept:
        return ""
    if name == "all":
        run = sorted(set(res["replan_ms_by_study"]) - set(kept))
        return f"; pooled over the studies run here ({', '.join(run)})"
    return "; kept from an earlier study, not re-run" if name in kept else ""


def _rows_multiswing_mpc(m, pct):
    ks = [k for k in ("open_loop", "feedback", "feedback_event", "mpc", "mpc_delayed") if k in m]
    rows = [(f"multi-swing +-{100 * e:g} %: " + " / ".join(
        {"feedback_event": "feedback (event-based)"}.get(k, k.replace("_", " ")) for k in ks),
             "target (delayed) " + {0.01: ">= 95 %", 0.02: ">= 90 %", 0.05: ">= 70 %"}.get(e, "-"),
             " / ".join(pct(m[k][i]) for k in ks),
             f"{m['samples']} batched / {m['mpc_samples']} event-based samples" +
             _intervals(m, i) +
             ("; the MPCs estimate the perturbed parameters online" if m.get("adaptive")
              else ""))
            for i, e in enumerate(m["mismatch"])]
    rows.append(("multi-swing, feedback with time-based grasps", "-", " / ".join(
        f"+-{100 * e:g} %: {pct(v)}" for e, v in zip(m["mismatch"], m["feedback_time_based"], strict=True)),
        "feedback column above: state-triggered grasps, as MPC"))
    t = m["timing_errors"]
    rows.append((f"multi-swing grasp timing +-{t['ms']:g} ms: open loop / feedback", "-",
                 f"{pct(t['open_loop'])} / {pct(t['feedback'])}", "MPC: not run"))
    return rows


def _intervals(m, i):
    """The 95 % Wilson intervals of the MPCs' rates at mismatch level ``i``."""
    from .montecarlo import success_interval
    out = []
    for k in ("mpc", "mpc_delayed"):
        runs = m.get("event_runs", {}).get(k)
        if runs is not None and m[k][i] is not None:
            lo, hi = success_interval(m[k][i], len(runs[i]))
            out.append(f"{k.replace('_', ' ')} {100 * lo:.0f}-{100 * hi:.0f} %")
    return "; 95 % intervals: " + ", ".join(out) if out else ""


def _rows_hopping_mpc(h):
    ks = [k for k in ("feedback", "mpc", "mpc_delayed") if f"pushes_recovered_{k}" in h]
    rows = [] if not h["pushes_total"] else [   # a part of the study without the push map
        ("hopping pushes recovered: " + " / ".join(k.replace("_", " ") for k in ks),
         ">= 36 (MPC)", " / ".join(str(h[f"pushes_recovered_{k}"]) for k in ks) +
         f" of {h['pushes_total']}", "6 s runs, recovered: no fall")]
    amps = sorted({v.get("amplitude_m") for v in h["uneven"].values()} - {None})
    for A in amps:
        runs = [v for v in h["uneven"].values() if v.get("amplitude_m") == A]
        rows.append((f"hops before a fall, +-{100 * A:g} cm ground (fewest over seeds "
                     f"{sorted({v.get('seed', 0) for v in runs})}): " + " / ".join(k.replace("_", " ") for k in ks),
                     "1000 (MPC, +-5 cm)" if A >= 0.05 else "-",
                     " / ".join(str(min(v["hops"] for v in runs if v["controller"] == k))
                                for k in ks) + ("" if any(v["fell"] for v in runs) else
                                                " (no fall)"),
                     f"of {max(v.get('hops_asked', h['hops_target']) for v in runs)} asked "
                     f"on {len(runs) // len(ks)} terrain(s)"))
    return rows


def _sizes(res):
    """The sizes of the studies in ``res`` (multi-swing samples, pushes, hops, swing samples)."""
    out = []
    if "multiswing" in res:
        m = res["multiswing"]
        out.append(f"multi-swing {m['samples']} batched / {m['mpc_samples']} event-based per level")
    if "hopping" in res:
        h = res["hopping"]
        asked = sorted({v.get("hops_asked", h["hops_target"]) for v in h["uneven"].values()})
        out.append(f"{h['pushes_total']} pushes, {'/'.join(map(str, asked))} hops asked "
                   f"on {len(h['uneven'])} runs")
    if "single_swing" in res:
        s = res["single_swing"]
        out.append(f"single swing {s['samples']} / {s['mpc_samples']}")
    return "; ".join(out)
