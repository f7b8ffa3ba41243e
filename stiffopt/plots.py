"""Figures like the paper's (matplotlib, Agg backend: files only, no screen).

Functions take experiment data and return a :class:`matplotlib.figure.Figure` (or write
an animation file); :func:`save` writes a figure as PNG. The hopper's figures are in
:mod:`stiffopt.plots_hopping`, the robustness study's in :mod:`stiffopt.robustness_plots`.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402

from .problems import brachiation as bx  # noqa: E402
from .io import atomic_path  # noqa: E402


def _written(fig, path, write):
    """Run ``write(tmp)`` on a temporary name, rename it to ``path`` and close ``fig``."""
    try:
        with atomic_path(path) as tmp:
            write(tmp)
    finally:
        plt.close(fig)
    return Path(path)


def save(fig, path):
    """Write ``fig`` to ``path`` atomically (format from the suffix) and close it."""
    fmt = Path(path).suffix[1:] or "png"
    return _written(fig, path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight",
                                                       format=fmt))


def save_animation(anim, fig, path, fps):
    return _written(fig, path, lambda tmp: anim.save(tmp, writer=PillowWriter(fps=fps)))


def _links(x, robot, pivot=(0.0, 0.0), sign=1.0):
    q1, q12 = x[..., 0], x[..., 0] + x[..., 1]
    e = np.stack([pivot[0] + sign * robot.l1 * np.sin(q1), pivot[1] - robot.l1 * np.cos(q1)], -1)
    g = e + np.stack([sign * robot.l2 * np.sin(q12), -robot.l2 * np.cos(q12)], -1)
    return np.broadcast_to(np.asarray(pivot), e.shape), e, g


def stick_figure(ax, xs, robot, bars, frames=12, color="C0", alpha_min=0.25):
    """Draw stick figures of the states ``xs (S, 8)`` and the bars on ``ax``."""
    idx = np.linspace(0, len(xs) - 1, frames).round().astype(int)
    p, e, g = _links(xs[idx], robot)
    for i, k in enumerate(range(len(idx))):
        a = alpha_min + (1 - alpha_min) * i / max(len(idx) - 1, 1)
        ax.plot([p[k, 0], e[k, 0], g[k, 0]], [p[k, 1], e[k, 1], g[k, 1]], "-o", color=color,
                alpha=a, lw=2, ms=3)
    _, _, gt = _links(xs, robot)
    ax.plot(gt[:, 0], gt[:, 1], ":", color="k", lw=1, label="gripper path")
    ax.plot([b for b in bars], [0.0] * len(bars), "ks", ms=8, label="bars")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def swing_figure(data: dict):
    """Fig. 3: (a) the swing, (b) joint angles and servo positions, (c) torque, spring
    tension and joint stiffness; optimal T thick, fixed horizons thin."""
    sol, prob = data["solution"], data["problem"]
    p = prob.params
    robot = p["robot"]
    fig = plt.figure(figsize=(13, 8.5))
    gs = fig.add_gridspec(3, 3, width_ratios=[1.35, 1, 1])
    ax = fig.add_subplot(gs[:, 0])
    d_start = float(data.get("results", {}).get("settings", {}).get("d_start", bx.D_START))
    d_target = float(p["target"][0])
    stick_figure(ax, sol.x[0], robot, [-d_start, 0.0, d_target])
    ax.set_title(f"(a) optimal swing, T = {sol.final_time:.3f} s")
    ax.legend(loc="upper center", fontsize=8)
    series = []
    for f in data["fixed"]:
        t = np.linspace(0, f["T"], f["x"].shape[0])
        series.append((t, f["x"], np.vstack([f["u"], f["u"][-1:]]), False, f["T"]))
    t = sol.t[0]
    series.append((t, sol.x[0], np.vstack([sol.u[0], sol.u[0][-1:]]), True, sol.final_time))
    axes_b = [fig.add_subplot(gs[i, 1]) for i in range(3)]
    axes_c = [fig.add_subplot(gs[i, 2]) for i in range(3)]
    for t, x, u, opt, T in series:
        kw = dict(color="C0", lw=2.4, zorder=5) if opt else dict(color="0.6", lw=0.9)
        axes_b[0].plot(t, x[:, 0], **kw)
        axes_b[1].plot(t, x[:, 1], **kw)
        axes_b[1].plot(t, x[:, 4], ls="--", **kw)
        axes_b[2].plot(t, x[:, 5], **kw)
        tau, F, k = bx.actuator_profiles(x, u, p)
        axes_c[0].plot(t, tau, **kw)
        axes_c[1].plot(t, F, **kw)
        axes_c[2].plot(t, k, **kw)
    labels_b = ["q1 [rad]", "q2 (solid), qm1 (dashed) [rad]", "qm2 [rad]"]
    labels_c = ["joint torque [N m]", "spring tension [N]", "joint stiffness [N m/rad]"]
    for a, lab in zip(axes_b, labels_b):
        a.set_ylabel(lab, fontsize=9)
        a.grid(alpha=0.3)
    for a, lab in zip(axes_c, labels_c):
        a.set_ylabel(lab, fontsize=9)
        a.grid(alpha=0.3)
    axes_b[0].set_title("(b) joints and servos")
    axes_c[0].set_title("(c) torque, tension, stiffness")
    axes_b[-1].set_xlabel("time [s]")
    axes_c[-1].set_xlabel("time [s]")
    Ts = [f["T"] for f in data["fixed"]]
    fixed = f"fixed T = {min(Ts):.2f} ... {max(Ts):.2f} s (grey)" if Ts else "no fixed T"
    fig.suptitle(f"Single swing, d_start = {d_start:.2f} m to d_target = {d_target:.2f} m: "
                 f"optimal T (blue) and {fixed}", fontsize=11)
    fig.tight_layout()
    return fig


def cost_curve_figure(res: dict):
    """J against fixed T, with the temporally optimized T* and J*."""
    fig, ax = plt.subplots(figsize=(6, 4))
    T = [d["T"] for d in res["dense_T"]]
    J = [d["J"] for d in res["dense_T"]]
    ax.plot(T, J, "o-", color="0.4", label="fixed T (iLQR)")
    bad = [d for d in res["dense_T"] if d.get("status", "CONVERGED") != "CONVERGED"]
    if bad:       # a solve that did not converge is shown as such, not as a point of the curve
        ax.plot([d["T"] for d in bad], [d["J"] for d in bad], "o", mfc="w", mec="C1", mew=1.5,
                label="fixed T, not CONVERGED (" + ", ".join(sorted({d["status"] for d in bad}))
                + ")")
    ax.plot([res["T_f"]], [res["J"]], "r*", ms=14, label="temporal optimization")
    ax.plot([res["paper"]["T_f"]], [res["paper"]["J"]], "bx", ms=10, mew=2, label="paper")
    ax.set_xlabel("movement duration T [s]")
    ax.set_ylabel("cost J")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    ax.set_title("Cost of the swing against its duration")
    fig.tight_layout()
    return fig


def stiffness_figure(data: dict):
    """Variable vs fixed stiffness: stick figures, u2 and spring tension."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for sol, prob, name, c in ((data["variable"], data["problem_variable"], "variable", "C0"),
                               (data["fixed"], data["problem_fixed"], "fixed", "C3")):
        p = dict(prob.params)
        if "u2" in sol.params:
            p["u2"] = float(sol.params["u2"])
        x = sol.x[0]
        u = sol.u[0] if sol.u[0].shape[1] == 2 else np.column_stack(
            [sol.u[0][:, 0], np.full(len(sol.u[0]), p["u2"])])
        u = np.vstack([u, u[-1:]])
        tau, F, k = bx.actuator_profiles(x, u, p)
        axes[0].plot(sol.t[0], x[:, 1], color=c, label=f"{name}: J = {sol.cost:.3f}, "
                     f"T = {sol.final_time:.3f} s")
        axes[1].plot(sol.t[0], u[:, 1], color=c, label=f"{name} u2")
        axes[1].plot(sol.t[0], x[:, 5], color=c, ls="--", label=f"{name} qm2")
        axes[2].plot(sol.t[0], F, color=c, label=name)
    axes[0].set_ylabel("elbow angle q2 [rad]")
    axes[1].set_ylabel("pre-tension command / servo [rad]")
    axes[2].set_ylabel("spring tension F [N]")
    for a in axes:
        a.set_xlabel("time [s]")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Optimal variable vs fixed stiffness (Sect. 4.4)")
    fig.tight_layout()
    return fig


def range_figure(res: dict):
    """Final gripper error against target distance, variable and fixed stiffness."""
    fig, ax = plt.subplots(figsize=(7, 4))
    d = [t["d_target"] for t in res["targets"]]
    ax.semilogy(d, [t["variable_error_m"] for t in res["targets"]], "o-", label="variable")
    ax.semilogy(d, [t["fixed_error_m"] for t in res["targets"]], "s-", label="fixed")
    ax.axhline(res["tolerance_m"], color="k", ls="--", lw=1, label="0.01 m tolerance")
    for kind, c in (("variable", "C0"), ("fixed", "C1")):
        lo, hi = res["paper"][kind]
        ax.axvspan(lo, hi, color=c, alpha=0.08, label=f"paper's {kind} range")
        bad = [(t["d_target"], t[f"{kind}_error_m"]) for t in res["targets"]
               if t.get(f"{kind}_status", "CONVERGED") != "CONVERGED"]
        if bad:
            ax.plot(*zip(*bad), "x", color="k", ms=8, mew=1.5,
                    label=f"{kind}: solve not CONVERGED")
    ax.set_xlabel("target distance d_target [m]")
    ax.set_ylabel("final gripper error [m]")
    ax.set_title("Reachable range from d_start = 0.42 m")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def swing_animation(xs, robot, bars, path, fps=25, seconds=None, title=""):
    """Write a GIF of the brachiator moving through states ``xs (S, 8)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = int(min(len(xs), 60 if seconds is None else seconds * fps))
    idx = np.linspace(0, len(xs) - 1, frames).round().astype(int)
    p, e, g = _links(xs[idx], robot)
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(bars, [0.0] * len(bars), "ks", ms=8)
    (line,) = ax.plot([], [], "-o", color="C0", lw=3, ms=5)
    ax.set_xlim(min(bars) - 0.2, max(bars) + 0.2)
    ax.set_ylim(-0.95, 0.25)
    ax.set_aspect("equal")
    ax.set_title(title)

    def update(i):
        line.set_data([p[i, 0], e[i, 0], g[i, 0]], [p[i, 1], e[i, 1], g[i, 1]])
        return (line,)

    return save_animation(FuncAnimation(fig, update, frames=len(idx), blit=True), fig, path, fps)


# ------------------------------------------------------------------------ multi-swing
def _world_chain(sol, problem, d_bars):
    """Stick-figure points of every phase in one world frame (bars at 0, d1, d1+d2, ...)."""
    p = problem.params
    robots = [p["robot"], p["robot_flipped"], p["robot"]]
    pivots = np.concatenate([[0.0], np.cumsum(d_bars)])
    out = []
    for j, xs in enumerate(sol.x):
        piv, e, g = _links(xs, robots[j], pivot=(pivots[j], 0.0))
        out.append((piv, e, g))
    return out, pivots


def multiswing_figure(data: dict, d_bars):
    sol, prob = data["full"], data["problem"]
    chain, bars = _world_chain(sol, prob, d_bars)
    fig = plt.figure(figsize=(13, 8))
    gs = fig.add_gridspec(3, 1, height_ratios=[1.4, 1, 1])
    ax = fig.add_subplot(gs[0])
    colors = ["C0", "C1", "C2"]
    for j, (piv, e, g) in enumerate(chain):
        idx = np.linspace(0, len(e) - 1, 25 if j == 0 else 8).round().astype(int)
        for k in idx:
            ax.plot([piv[k, 0], e[k, 0], g[k, 0]], [piv[k, 1], e[k, 1], g[k, 1]], "-",
                    color=colors[j], alpha=0.5, lw=1.2)
    ax.plot(bars, np.zeros_like(bars), "ks", ms=8)
    ax.set_aspect("equal")
    ax.set_title(f"(a) swing-up and two swings: T1 = {sol.switching_times[0]:.3f}, "
                 f"T2 = {sol.switching_times[1]:.3f}, Tf = {sol.final_time:.3f} s, J = {sol.cost:.2f}")
    t, x, _ = sol.concatenated()
    for r, (cols, lab) in enumerate([((0, 1), "q1, q2 [rad]"), ((4, 5), "qm1, qm2 [rad]")]):
        a = fig.add_subplot(gs[r + 1])
        for c in cols:
            a.plot(t, x[:, c], lw=1.2, label=["q1", "q2", "", "", "qm1", "qm2"][c])
        for T in sol.switching_times:
            a.axvline(T, color="k", ls="--", lw=1)
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper left")
    a.set_xlabel("time [s] (dashed: switching instants)")
    fig.tight_layout()
    return fig


def multiswing_animation(data: dict, d_bars, path, fps=20):
    sol, prob = data["full"], data["problem"]
    chain, bars = _world_chain(sol, prob, d_bars)
    frames = []
    for j, (piv, e, g) in enumerate(chain):
        step = max(1, int(round(1.0 / fps / (sol.t[j][1] - sol.t[j][0]))))
        frames += [(piv[k], e[k], g[k]) for k in range(0, len(e), step)]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(bars, np.zeros_like(bars), "ks", ms=8)
    (line,) = ax.plot([], [], "-o", color="C0", lw=3, ms=4)
    ax.set_xlim(-0.6, bars[-1] + 0.6)
    ax.set_ylim(-1.0, 0.5)
    ax.set_aspect("equal")

    def update(i):
        pv, e, g = frames[i]
        line.set_data([pv[0], e[0], g[0]], [pv[1], e[1], g[1]])
        return (line,)

    return save_animation(FuncAnimation(fig, update, frames=len(frames), blit=True), fig, path,
                           fps)


def mismatch_figure(rob: dict, raw: dict):
    """Multi-swing model-mismatch study: success rates against the size of the mismatch,
    and the distribution of the largest grasp error at one parameter spread."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    styles = {"open loop": ("C3", "o"), "feedback": ("C0", "s"),
              "feedback, state-triggered": ("C2", "^")}
    for kind, ax, xlab in (("parameters", axes[0], "parameter spread [+-%]"),
                           ("timing", axes[1], "grasp timing spread [+- ms]")):
        for mode, (c, mk) in styles.items():
            rows = [r for r in rob["rows"] if r["perturbation"] == kind and r["controller"] == mode]
            if not rows:
                continue
            xs = [100 * r["size"] if kind == "parameters" else r["size"] for r in rows]
            ax.plot(xs, [100 * r["success_rate"] for r in rows], marker=mk, color=c, label=mode)
        sizes = sorted({100 * r["size"] if kind == "parameters" else r["size"]
                        for r in rob["rows"] if r["perturbation"] == kind})
        if kind == "parameters":
            ax.set_xscale("log")
            ax.minorticks_off()
        ax.set_xticks(sizes, [f"{v:g}" for v in sizes])
        ax.set_xlabel(xlab)
        ax.set_ylabel("all three grasps within 1 cm [% of samples]")
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
        ax.set_title(f"{kind} mismatch ({rob['samples']} samples)")
    axes[0].legend(fontsize=8)
    spread = rob["spreads"][min(1, len(rob["spreads"]) - 1)]
    for mode, (c, _) in styles.items():
        e = raw.get(("parameters", spread, mode))
        if e is None:
            continue
        mx = np.sort(np.nan_to_num(np.max(e, axis=1), nan=10.0, posinf=10.0))
        axes[2].step(np.clip(mx, 1e-4, 2.0), np.arange(1, len(mx) + 1) / len(mx), color=c,
                     where="post", label=mode)
    axes[2].axvline(rob["tol_m"], color="k", lw=0.8, ls="--")
    axes[2].set_xscale("log")
    axes[2].set_xlabel("largest grasp error of the movement [m]")
    axes[2].set_ylabel("fraction of samples")
    axes[2].set_title(f"parameters +-{100 * spread:g} %")
    axes[2].grid(alpha=0.3)
    fig.tight_layout()
    return fig
