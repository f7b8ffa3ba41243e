"""The robustness study (issue 16) in parts, for runs too long for one process.

``stiffopt reproduce robustness --out DIR`` runs every study at the sizes of
:data:`stiffopt.experiments.robustness.FULL` in one process (hours on a 2-core CPU). This
script runs one study with some sizes overridden, so that parts run side by side, and then
merges the parts into the same ``results.json``, figures and report:

    python benchmarks/robustness_parts.py run NAME STUDY [key=value ...]   # -> PARTS/NAME.pkl
    python benchmarks/robustness_parts.py report OUT NAME ...            # merge, write OUT
    python benchmarks/robustness_parts.py report OUT NAME ... --keep OLD/results.json

``STUDY``: multiswing, hopping or single_swing; ``key=value``: entries of ``FULL`` as Python
literals (e.g. ``"magnitudes=(100.0, 200.0)"``, ``hop_amplitudes=(0.05,)``). Parts of one
study are merged by :func:`merge_hopping` (e.g. halves of the push map) and
:func:`merge_multiswing` (e.g. one mismatch level each). ``PARTS`` is the
folder of the ``--parts`` option (default ``robustness_parts``).
"""
from __future__ import annotations

import argparse
import ast
import pickle
import time
from pathlib import Path

import numpy as np

from stiffopt.experiments import robustness as R
from stiffopt.io import atomic_write


def merge_hopping(parts):
    """Hopping results of parts (push-map rows, terrains) as one study."""
    from stiffopt.mpc import replan_summary
    hs = [p["hopping"] for p in parts]
    keys = [k[len("map_"):] for k in hs[0] if k.startswith("map_")]
    with_map = [h for h in hs if h["magnitudes_N"]]
    out = {"magnitudes_N": [m for h in with_map for m in h["magnitudes_N"]],
           "phases": with_map[0]["phases"] if with_map else [],
           "hops_target": max(h["hops_target"] for h in hs if h["uneven"]) if any(
               h["uneven"] for h in hs) else hs[0]["hops_target"],
           "uneven": {k: {"hops_asked": h["hops_target"], **v} for h in hs
                      for k, v in h["uneven"].items()},
           "seeds": sorted({s for h in hs if h["uneven"] for s in h["seeds"]})}
    order = np.argsort(out["magnitudes_N"])
    out["magnitudes_N"] = [out["magnitudes_N"][i] for i in order]
    for k in keys:
        rows = [r for h in with_map for r in h[f"map_{k}"]]
        out[f"map_{k}"] = [rows[i] for i in order]
        out[f"pushes_recovered_{k}"] = int(np.sum(rows))
        runs = [v for v in out["uneven"].values() if v["controller"] == k]
        amps = sorted({v["amplitude_m"] for v in runs})
        for A in amps:
            out[f"hops_uneven_{k}_{100 * A:g}cm"] = min(v["hops"] for v in runs
                                                        if v["amplitude_m"] == A)
        if amps:
            out[f"hops_uneven_{k}"] = out[f"hops_uneven_{k}_{100 * max(amps):g}cm"]
    out["pushes_total"] = int(np.size(out["map_feedback"])) if with_map else 0
    replans = [r for p in parts for r in p["_replans"]]
    out["replan_ms"] = replan_summary(replans)
    return {"hopping": out, "_replans": replans, "wall_s": max(p["wall_s"] for p in parts),
            "settings": {"hopping_parts": [p["settings"] for p in parts]},
            "mpc_options_hopping": parts[0]["mpc_options_hopping"],
            **({"mpc_options_hopping_delayed": parts[0]["mpc_options_hopping_delayed"]}
               if "mpc_options_hopping_delayed" in parts[0] else {}), "quick": False}


def merge_multiswing(parts):
    """Multi-swing results of parts as one study: one mismatch level each, or robots
    ``mpc_first ...`` of a level each (``ms_mpc_first``), or some of the event-based
    controllers each (``ms_controllers``). A level's event-based runs of each controller
    are joined in robot order and its rates counted over them; the rest comes from the
    first part. Parts of one level must have drawn the same robots: their batched rates
    agree."""
    from stiffopt.mpc import replan_summary
    ms = [p["multiswing"] for p in parts]
    by_level = {}
    for i, m in enumerate(ms):
        for k, s in enumerate(m["mismatch"]):
            by_level.setdefault(s, []).append((m.get("mpc_first", 0), i, k))
    out = dict(ms[0])
    out["mismatch"] = sorted(by_level)
    batched = ("open_loop", "feedback", "feedback_time_based")
    events = [k for k in R.EVENT_CONTROLLERS if any(k in m["event_runs"] for m in ms)]
    for key in batched + tuple(events):
        out[key] = []
    out["event_runs"] = {key: [] for key in events}
    counts = {key: [] for key in events}
    for s in out["mismatch"]:
        level = sorted(by_level[s])
        for key in batched:
            vals = [ms[i][key][k] for _, i, k in level]
            if not np.allclose(vals, vals[0]):
                raise ValueError(f"merge_multiswing: {key} at +-{100 * s:g} % differs "
                                 f"between parts ({vals}): not the same robots")
            out[key].append(vals[0])
        for key in events:
            have = [(f, i, k) for f, i, k in level if key in ms[i]["event_runs"]]
            spans = [(f, f + len(ms[i]["event_runs"][key][k])) for f, i, k in have]
            if not spans or spans[0][0] != 0 or any(
                    e != f for (_, e), (f, _) in zip(spans[:-1], spans[1:])):
                raise ValueError(f"merge_multiswing: the parts of +-{100 * s:g} % run {key} "
                                 f"on robots {spans}, not one range from 0")
            runs = [r for _, i, k in have for r in ms[i]["event_runs"][key][k]]
            out["event_runs"][key].append(runs)
            out[key].append(float(np.mean([r["success"] for r in runs])))
            counts[key].append(len(runs))
    out["event_samples"] = counts
    per = {"/".join(map(str, c)) for c in counts.values()}
    out["mpc_samples"] = per.pop() if len(per) == 1 else ", ".join(
        f"{key.replace('_', ' ')} {'/'.join(map(str, c))}" for key, c in counts.items())
    out["mpc_first"] = 0
    out["nominal_per_part"] = [m["nominal"] for m in ms]
    replans = [r for p in parts for r in p["_replans"]]
    out["replan_ms"] = replan_summary(replans)
    return {**{k: v for k, v in parts[0].items() if k not in ("multiswing", "_replans")},
            "multiswing": out, "_replans": replans, "wall_s": max(p["wall_s"] for p in parts)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", default="robustness_parts")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("name")
    r.add_argument("study", choices=R.STUDIES)
    r.add_argument("settings", nargs="*")
    w = sub.add_parser("report")
    w.add_argument("out")
    w.add_argument("names", nargs="+")
    w.add_argument("--keep", metavar="RESULTS_JSON",
                   help="an earlier study's results.json: the studies none of the parts "
                        "ran are taken from it, not re-run (robustness.keep)")
    a = ap.parse_args()
    parts = Path(a.parts)
    if a.cmd == "run":
        kw = {k: ast.literal_eval(v) for k, v in (s.split("=", 1) for s in a.settings)}
        res = R.run_robustness(studies=(a.study,), progress=lambda m: print(
            time.strftime("%H:%M:%S"), m, flush=True), **kw)
        parts.mkdir(parents=True, exist_ok=True)
        atomic_write(parts / f"{a.name}.pkl", pickle.dumps(res))
        print(f"wrote {parts / a.name}.pkl ({res['wall_s']:.0f} s)")
        return
    from stiffopt.report import reproduce_robustness
    loaded = [pickle.loads((parts / f"{n}.pkl").read_bytes()) for n in a.names]
    hop = [p for p in loaded if "hopping" in p]
    msw = [p for p in loaded if "multiswing" in p]
    rest = [p for p in loaded if "hopping" not in p and "multiswing" not in p]
    if hop:
        rest.append(merge_hopping(hop))
    if msw:
        rest.append(merge_multiswing(msw))
    res = R.merge(rest)
    # each part's settings (the full configuration with its overrides), by part
    res["settings"] = {n: p["settings"] for n, p in zip(a.names, loaded)}
    res["parts"] = list(a.names)
    note = ""
    if a.keep:
        import json
        res = R.keep(res, json.loads(Path(a.keep).read_text()), a.keep)
        k = res["kept_from"]
        note = (f"Not re-run here, kept from `{a.keep}` (parts {k['parts']}): "
                f"{', '.join(k['studies'])}. The pooled re-plan times and their figure are "
                "the studies run here; the kept studies' own rows give theirs.")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    _, rows = reproduce_robustness(out, res=res, note=note)
    if "multiswing" in res and "event_runs" in res["multiswing"]:
        from stiffopt import plots
        from stiffopt.robustness_plots import multiswing_errors_figure
        plots.save(multiswing_errors_figure(res["multiswing"]), out / "multiswing_grasp_errors.png")
    for row in rows:
        print(" | ".join(map(str, row)))


if __name__ == "__main__":
    main()
