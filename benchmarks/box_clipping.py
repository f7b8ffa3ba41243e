"""What shortens the line-search steps of box-limited problems: the clipping of the
forward pass (measured, docs/findings.md "Session 32").

The forward pass applies :math:`\\mathrm{clip}(u + \\alpha l + L \\delta x)`. Where the
feedback of a free control drives it past its bound, the clipped closed loop leaves the
local model the backward pass was computed for. This script runs fixed-time solves from
the zero guess with the default options, one iteration at a time, and at every iteration
whose accepted step is shorter than 1 (or rejected) it rolls the same step out at
:math:`\\alpha = 1` twice: clipped (the forward pass) and with the bounds removed (the law
the model describes). A short step counts as *clipping-limited* where the unclipped full
step passes the line search's own test (Armijo, ``ILQROptions.c1``) and the clipped one
does not.

    python benchmarks/box_clipping.py [--N 400] [--max-iter 200] [--out FILE]

Problems: the paper's swing (d_start 0.42 m, d_target 0.46 m) at T* 0.8065 s and the swing
0.38 -> 0.62 m at its T* 0.813 s (T* of N = 400), the multi-swing with w_q = 1000 at its
nominal durations (dt 10 ms, from its experiment's chain start), the suite's box-limited
problems at their start durations, and, where example-robot-data is installed (the bench
extra), Crocoddyl's torque-boxed double pendulum (``crocoddyl_peer.py``) at N 100 and N.
Prints one row per problem and writes JSON, and next to it a figure (``.png``): the accepted
step of every iteration, the clipping-limited ones marked.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import stiffopt as so  # noqa: E402
from stiffopt import ilqr  # noqa: E402
from stiffopt.io import atomic_write  # noqa: E402
from stiffopt.solver import initial_controls, traced_options  # noqa: E402


SWINGS = ((0.42, 0.46, 0.8065), (0.38, 0.62, 0.813))
"""``(d_start, d_target, T)``: the paper's swing and the suite's slowest fixed-time task
(session 23's), each at its temporal optimum's T (benchmarks/RESULTS.md)."""


def cases(N):
    """``(name, problem, durations, guess)`` of the box-limited problems."""
    from stiffopt.experiments import brachiation as bx
    from suite import problems
    out = [(f"swing_{ds:.2f}_to_{dt:.2f}", bx.swing_problem(d_start=ds, d_target=dt, N=N),
            np.array([T]), np.zeros(2)) for ds, dt, T in SWINGS]
    for sp in problems.all_problems():
        prob = sp.stiffopt_problem()
        d = prob.data()
        if np.any(np.isfinite(d.u_min)) or np.any(np.isfinite(d.u_max)):
            out.append((sp.name, prob, np.asarray(prob.durations), sp.guess))
    out.append(multiswing_case())
    try:
        import crocoddyl_peer as cp
        _, P = cp.pendulum_numbers()
        for n in (100, N):
            out.append((f"double_pendulum_bounded_N{n}", cp.pendulum_stiffopt(n, P, True),
                        None, np.zeros(2)))
    except ImportError as e:
        print(f"double pendulum skipped ({e})")
    return out


def _full_steps(prob, data, free, prev, options):
    """The iteration's own backward pass at ``prev`` and the cost changes of its full step,
    clipped and unclipped, with the expected reduction."""
    d = ilqr.derivatives(prob, data, prev.xs, prev.us)
    l, L, dV1, dV2 = ilqr.regularized_backward(prob, data, d, prev, options)[0][:4]
    return tuple(ilqr.forward_pass(prob, dd, prev.xs, prev.us, l, L, 1.0)[2] - prev.cost
                 for dd in (data, free)) + (jnp.maximum(-(dV1 + dV2), 0.0),)


_jit_full_steps = jax.jit(_full_steps, static_argnums=0)


def multiswing_case(dt=0.01, w_q=1000.0):
    """The multi-swing at the issue's stiffer joint-limit penalty, fixed nominal durations,
    started as its experiment's chain is (the swing-up solved alone from the pumping law,
    zeros after it)."""
    from stiffopt.experiments.multiswing import chain_start
    from stiffopt.problems import multiswing as ms
    mp, guess, _ = chain_start(dt, w_q)
    return (f"multiswing_wq{w_q:g}_dt{dt:g}", mp, np.asarray(ms.T_NOMINAL), guess)


def measure(prob, durations, guess, max_iter):
    """Per-iteration record of one fixed-time solve (see the module docstring)."""
    options = traced_options(so.ILQROptions(max_iter=max_iter))
    data = prob.data(durations=durations)
    us = initial_controls(prob, guess)
    state = ilqr.jit_init(prob, data, us, options)
    free = data._replace(u_min=jnp.full(data.u_min.shape, -jnp.inf),
                         u_max=jnp.full(data.u_max.shape, jnp.inf))
    rows = []
    while int(state.status) == ilqr.RUNNING:
        prev = state
        state = ilqr.jit_step(prob, data, prev, options)
        alpha = float(state.alpha)
        if alpha >= 1.0:
            rows.append({"alpha": alpha, "clipping_limited": False})
            continue
        clipped, unclipped, expected = map(float, _jit_full_steps(prob, data, free, prev,
                                                                  options))
        full = {"clipped": clipped, "unclipped": unclipped}
        ok = {k: np.isfinite(v) and v < 0 and -v > float(options.c1) * expected
              for k, v in full.items()}
        rows.append({"alpha": alpha, "full_step_clipped": full["clipped"],
                     "full_step_unclipped": full["unclipped"], "expected": expected,
                     "clipping_limited": bool(ok["unclipped"] and not ok["clipped"])})
    return rows, ilqr.Status(int(state.status)).name, float(state.cost)


def figure(results, path):
    """Accepted step per iteration, one panel per problem; clipping-limited steps marked."""
    import matplotlib.pyplot as plt

    from stiffopt.plots import save        # Agg, atomic write
    shown = [r for r in results if r["short_steps"]]
    fig, axes = plt.subplots(len(shown), 1, figsize=(7, 1.6 * len(shown) + 0.6), sharex=True,
                             squeeze=False)
    for ax, r in zip(axes[:, 0], shown):
        a = np.array([max(row["alpha"], 2.0 ** -16) for row in r["rows"]])
        lim = np.array([row["clipping_limited"] for row in r["rows"]])
        it = np.arange(1, len(a) + 1)
        ax.semilogy(it, a, color="0.6", lw=0.8)
        ax.semilogy(it[~lim], a[~lim], ".", color="C0", ms=4, label="other")
        ax.semilogy(it[lim], a[lim], "x", color="C3", ms=4, label="clipping-limited")
        ax.set_ylim(2.0 ** -17, 2.0)
        ax.set_ylabel("step")
        ax.set_title(f"{r['problem']}: {r['clipping_limited']} of {r['short_steps']} short "
                     f"steps clipping-limited", fontsize=8, loc="left")
    axes[0, 0].legend(frameon=False, fontsize=7, loc="lower right")
    axes[-1, 0].set_xlabel("iteration (rejected steps at the bottom)")
    fig.tight_layout()
    save(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--N", type=int, default=400, help="steps of the swing and pendulum")
    ap.add_argument("--max-iter", type=int, default=200)
    ap.add_argument("--out", default="bench/box_clipping.json")
    a = ap.parse_args(argv)
    if a.N < 2 or a.max_iter < 1:
        raise SystemExit("--N must be >= 2 and --max-iter >= 1")
    results = []
    print(f"{'problem':30s} {'status':15s} {'iter':>5s} {'J':>12s} {'short':>6s} "
          f"{'clip-lim':>8s} {'median a':>9s}  time", flush=True)
    for name, prob, dur, guess in cases(a.N):
        t0 = time.perf_counter()
        rows, status, J = measure(prob, dur, guess, a.max_iter)
        short = [r for r in rows if r["alpha"] < 1.0]
        lim = [r for r in short if r["clipping_limited"]]
        med = float(np.median([r["alpha"] for r in short])) if short else float("nan")
        results.append({"problem": name, "status": status, "iterations": len(rows), "J": J,
                        "short_steps": len(short), "clipping_limited": len(lim),
                        "median_short_alpha": med, "rows": rows})
        print(f"{name:30s} {status:15s} {len(rows):5d} {J:12.6g} {len(short):6d} "
              f"{len(lim):8d} {med:9.3g}  {time.perf_counter() - t0:.1f} s", flush=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, json.dumps({"N": a.N, "max_iter": a.max_iter, "problems": results},
                                 indent=2))
    fig = out.with_suffix(".png")
    figure(results, fig)
    print(f"wrote {out}, {fig}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
