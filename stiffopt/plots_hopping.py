"""Figures of the hopper (paper Sect. 6): Fig. 10, the event-based runs, the push-recovery
maps and an animation (matplotlib Agg, through :mod:`stiffopt.plots`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.animation import FuncAnimation

from .plots import save_animation, plt


def _hopper_segments(x, body=0.25):
    hip = x[:2]
    toe = hip + x[4] * np.array([np.sin(x[2]), -np.cos(x[2])])
    b = body * np.array([np.cos(x[3]), np.sin(x[3])])
    return hip, toe, hip - b, hip + b


def hopping_figure(sim: dict, pushes=(), t_window=(0.7, 3.9), title=""):
    """Fig. 10: (a) stick figures, (b) forward velocity, height, leg and hip angles,
    (c) controls and stiffnesses; pushes shaded."""
    t, x, u = sim["t"], sim["x"], sim["u"]
    fig = plt.figure(figsize=(13, 9))
    gs = fig.add_gridspec(4, 2, height_ratios=[1.2, 1, 1, 1])
    ax = fig.add_subplot(gs[0, :])
    sel = np.where((t >= t_window[0]) & (t <= t_window[1]))[0]
    for k in sel[:: max(1, len(sel) // 45)]:
        hip, toe, b0, b1 = _hopper_segments(x[k])
        ax.plot([hip[0], toe[0]], [hip[1], toe[1]], "-", color="C0", lw=1)
        ax.plot([b0[0], b1[0]], [b0[1], b1[1]], "-", color="C3", lw=2)
    ax.axhline(0, color="k", lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_title(f"(a) movement from t = {t_window[0]} to {t_window[1]} s {title}")
    panels = [(1, 0, [(x[:, 5], "dx [m/s]")]), (2, 0, [(x[:, 1], "y_com [m]")]),
              (3, 0, [(x[:, 2], "theta (leg)"), (x[:, 3], "phi (hip/body)")]),
              (1, 1, [(u[:, 0], "u1 hip torque [N m]"), (u[:, 1], "u2 leg force [N]")]),
              (2, 1, [(u[:, 2], "u3 hip stiffness [N m/rad]")]),
              (3, 1, [(u[:, 3], "u4 leg stiffness [N/m]")])]
    for r, c, series in panels:
        a = fig.add_subplot(gs[r, c])
        for y, lab in series:
            a.plot(t, y, lw=1, label=lab)
        for t0, dur, fx in pushes:
            a.axvspan(t0, t0 + dur, color="orange", alpha=0.4)
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
        if r == 3:
            a.set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def cycles_figure(sims: dict):
    """Forward velocity of the event-based runs of each controller."""
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for name, sim in sims.items():
        ax.plot(sim["t"], sim["x"][:, 5], lw=0.8,
                label=f"{name}: {sim['cycles']} hops{' then fell' if sim['failed'] else ''}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("forward velocity [m/s]")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Event-based running with the optimized feedback laws")
    fig.tight_layout()
    return fig


def push_map(a, ok, phases, magnitudes, name: str):
    """Draw on axes ``a`` a push-recovery map: ``ok (M, P)`` (recovered or not) for the push
    magnitudes ``(M,)`` [N] and the push times ``(P,)`` [fraction of the cycle]."""
    ok = np.asarray(ok, dtype=float)
    a.imshow(ok, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto", origin="lower")
    a.set_xticks(range(len(phases)), [f"{p:.2f}" for p in phases])
    a.set_yticks(range(len(magnitudes)), [f"{m:g}" for m in magnitudes])
    a.set_xlabel("push time within the cycle [fraction of T_f]")
    a.set_title(f"{name}: recovered {int(ok.sum())}/{ok.size}")


def robustness_figure(rob: dict):
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for a, name in zip(axes, ("complete", "individual")):
        push_map(a, rob[name], rob["phases"], rob["magnitudes_N"], name)
    axes[0].set_ylabel("push force F_x [N] (0.05 s)")
    fig.tight_layout()
    return fig


def hopping_animation(sim, path, fps=25, t_end=4.0):
    path = Path(path)
    t, x = sim["t"], sim["x"]
    ts = np.arange(0, min(t_end, t[-1]), 1.0 / fps)
    idx = np.searchsorted(t, ts).clip(0, len(t) - 1)
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.axhline(0, color="k")
    (leg,) = ax.plot([], [], "-", color="C0", lw=2)
    (body,) = ax.plot([], [], "-", color="C3", lw=4)
    ax.set_ylim(-0.05, 1.2)
    ax.set_aspect("equal")

    def update(i):
        hip, toe, b0, b1 = _hopper_segments(x[idx[i]])
        leg.set_data([hip[0], toe[0]], [hip[1], toe[1]])
        body.set_data([b0[0], b1[0]], [b0[1], b1[1]])
        ax.set_xlim(hip[0] - 1.2, hip[0] + 1.2)
        ax.set_title(f"t = {ts[i]:.2f} s")
        return leg, body

    return save_animation(FuncAnimation(fig, update, frames=len(idx), blit=False), fig, path,
                           fps)
