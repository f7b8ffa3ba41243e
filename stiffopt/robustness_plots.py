"""Figures of the robustness study (``stiffopt reproduce robustness``): success against
mismatch for the three controllers, the hopping push maps, the re-plan times."""
from __future__ import annotations

import numpy as np

from .montecarlo import success_interval
from .plots import plt
from .plots_hopping import push_map

CONTROLLERS = (("open_loop", "open loop", "0.5", "x"),
               ("feedback", "time-indexed feedback", "C0", "o"),
               ("feedback_event", "time-indexed feedback, MPC's simulator and samples", "C1",
                "D"),
               ("mpc", "MPC", "C2", "s"), ("mpc_delayed", "MPC, compute delay applied", "C3", "^"))


#: issue 16's targets for the delayed MPC: mismatch -> all three grasps [%]
MULTISWING_TARGETS = {0.01: 95.0, 0.02: 90.0, 0.05: 70.0}


def multiswing_figure(m: dict):
    fig, ax = plt.subplots(figsize=(6.5, 4))
    s = 100 * np.asarray(m["mismatch"])
    shown = [c for c in CONTROLLERS if c[0] in m]
    for n, (key, label, color, marker) in enumerate(shown):
        rates = np.asarray(m[key], dtype=float)
        ci = 100 * np.array([success_interval(v, k) for v, k in
                             zip(rates, _sample_counts(m, key), strict=True)])
        # side by side at each level (log axis: a factor), so that the intervals show
        ax.errorbar(s * (1 + 0.025 * (n - (len(shown) - 1) / 2)), 100 * rates,
                    yerr=np.abs(ci.T - 100 * rates), marker=marker, color=color, label=label,
                    capsize=3, lw=1.2)
    goal = [(v, MULTISWING_TARGETS[e]) for v, e in zip(s, m["mismatch"]) if e in MULTISWING_TARGETS]
    if goal:
        ax.scatter(*zip(*goal), marker="_", s=400, color="k", zorder=5,
                   label="target (issue 16, delayed MPC)")
    ax.set_xscale("log")
    ax.set_xticks(s, [f"{v:g}" for v in s])
    ax.minorticks_off()
    ax.set_xlabel("parameter mismatch +-s [%]")
    ax.set_ylabel("all three grasps within 1 cm [%]")
    ax.set_ylim(-3, 103)
    plan = m.get("plan", {}).get("grasp_errors_m")
    note = "" if plan is None else ("\nthe plan's own grasp errors on its model: " + " / ".join(
        f"{1e3 * e:.1f}" for e in plan) + " mm (success: all < 10 mm)")
    ax.set_title(f"multi-swing ({m['samples']} samples open loop / feedback, "
                 f"{m['mpc_samples']} MPC; 95 % Wilson intervals){note}", fontsize=9)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.grid(alpha=0.3)
    return fig


def _sample_counts(m: dict, key: str):
    """Per mismatch level, the number of samples behind ``m[key]``'s rate: the event-based
    runs where they were kept, the batched samples otherwise."""
    runs = m.get("event_runs", {}).get(key)
    return [len(r) for r in runs] if runs is not None else [m["samples"]] * len(m["mismatch"])


def multiswing_errors_figure(m: dict):
    """Per bar, the gripper's distance from it at each event-based run's grasp, or its
    closest approach where that bar was missed (``m["event_runs"]``), against the
    mismatch: which bar each controller loses."""
    keys = [c for c in CONTROLLERS if c[0] in m.get("event_runs", {})]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True)
    levels = 100 * np.asarray(m["mismatch"])
    for j, ax in enumerate(axes):
        for n, (key, label, color, marker) in enumerate(keys):
            xs, ys = [], []
            for s, runs in zip(levels, m["event_runs"][key], strict=True):
                e = [r["errors_mm"][j] for r in runs if len(r["errors_mm"]) > j]
                xs += [s * (1 + 0.08 * (n - 1))] * len(e)
                ys += e
            ax.scatter(xs, ys, s=14, color=color, marker=marker, alpha=0.7,
                       label=label if j == 0 else None)
        ax.axhline(10.0, color="k", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(levels, [f"{v:g}" for v in levels])
        ax.minorticks_off()
        ax.set_xlabel("parameter mismatch +-s [%]")
        ax.set_title(f"bar {j + 1}", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("gripper to bar [mm] (grasp: < 10 mm)")
    fig.suptitle("multi-swing, event-based runs: the gripper's distance from each bar at its "
                 "grasp, or its closest approach to the first bar missed", fontsize=10)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=len(keys),
               fontsize=8)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    return fig


def _uneven_panel(b, h: dict):
    """Hops before a fall per uneven-ground run, against the hops asked."""
    names = sorted(h["uneven"])
    vals = [h["uneven"][n]["hops"] for n in names]
    colors = ["C3" if "delayed" in n else "C2" if n.startswith("mpc") else "C0" for n in names]
    b.barh(range(len(names)), vals, color=colors)
    for i, n in enumerate(names):
        b.text(vals[i], i, f" {vals[i]}{' fell' if h['uneven'][n]['fell'] else ''}",
               va="center", fontsize=6)
    b.set_yticks(range(len(names)), [n.replace("mpc_delayed", "MPC delay").replace(
        "mpc", "MPC").replace("_", " +-", 1).replace("_", " ")
        for n in names], fontsize=6)
    b.axvline(h["hops_target"], color="k", ls="--", lw=1)
    b.set_xlabel(f"hops before a fall (of {h['hops_target']})")
    b.set_title("uneven ground (touch-down on a new height)", fontsize=9)


def hopping_figure(h: dict):
    """The push maps (one panel per controller, where the map was run) beside the hops over
    uneven ground (where terrains were run): a part of the study may hold either alone."""
    maps = [(k, n) for k, n in (("map_feedback", "time-indexed feedback"), ("map_mpc", "MPC"),
                                ("map_mpc_delayed", "MPC, compute delay"))
            if k in h and np.size(h[k])]
    ground = bool(h.get("uneven"))
    if not maps and not ground:
        raise ValueError("hopping results: neither a push map nor uneven-ground runs to plot")
    fig, axes = plt.subplots(1, len(maps) + ground, figsize=(4.3 * len(maps) + 4 * ground, 3.8),
                             squeeze=False)
    axes = axes[0]
    for a, (key, name) in zip(axes, maps):
        push_map(a, h[key], h["phases"], h["magnitudes_N"], name)
    if maps:
        axes[0].set_ylabel("push force F_x [N] (0.05 s)")
    if ground:
        _uneven_panel(axes[-1], h)
    fig.tight_layout()
    return fig


def single_swing_figure(s: dict):
    import textwrap
    fig, ax = plt.subplots(figsize=(7, 3.6))
    keys = [k for k in CONTROLLERS if k[0] in s]
    ax.bar(range(len(keys)), [100 * s[k[0]] for k in keys], color=[k[2] for k in keys])
    ax.set_xticks(range(len(keys)), [textwrap.fill(k[1], 16) for k in keys], fontsize=7)
    ax.set_ylabel("grasp within 1 cm [%]")
    ax.set_ylim(0, 105)
    ax.set_title(f"single swing, +-{100 * s['mismatch']:g} % mismatch ({s['samples']} batched "
                 f"samples: first two bars; {s['mpc_samples']} event-based: the others)",
                 fontsize=9)
    return fig


def replan_figure(replans, target_ms=50.0):
    """Histograms of the re-plans' wall and CPU times (the delayed controllers wait for
    the CPU time), on log-spaced bins: the times span three decades (the multi-swing's
    early re-plans take seconds, the periodic ones tens of ms)."""
    fig, ax = plt.subplots(figsize=(6, 3.2))
    wall = np.array([1e3 * r.compute_s for r in replans])
    cpu = np.array([1e3 * r.cpu_s for r in replans if r.cpu_s is not None])
    both = np.concatenate([wall, cpu])
    both = both[both > 0]
    if len(both):
        bins = np.geomspace(both.min(), both.max(), 50)
        for ms, name, color in ((wall, "wall", "C0"), (cpu, "CPU", "C2")):
            if len(ms):
                ax.hist(ms[ms > 0], bins=bins, histtype="step", color=color, lw=1.5,
                        label=f"{name}, median {np.median(ms):.0f} ms")
                ax.axvline(np.median(ms), color=color, lw=0.8)
        ax.set_xscale("log")
    ax.axvline(target_ms, color="C3", ls="--", label=f"target {target_ms:g} ms")
    ax.set_xlabel("re-plan compute time [ms] (this CPU)")
    ax.set_ylabel("re-plans")
    ax.legend(fontsize=8)
    return fig
