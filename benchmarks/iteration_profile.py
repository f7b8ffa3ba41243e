"""Where an iLQR iteration spends its time: one compiled function per part, timed apart.

Parts: ``linearize`` (step Jacobians by autodiff), ``quadratize`` (cost gradients and
Hessians), ``backward`` (Riccati recursion with jumps and the box QP), ``forward`` (one
closed-loop rollout with its cost) and the whole compiled ``ilqr_step`` (which also runs
the line search and may run several forward passes). Medians of repeats after compiling.
Optionally writes a ``jax.profiler`` trace (``--trace DIR``, view with TensorBoard or
Perfetto).

    python benchmarks/iteration_profile.py [--N 400] [--repeats 20] [--trace DIR]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from stiffopt import ilqr
from stiffopt.solver import initial_controls, traced_options

sys.path.insert(0, str(Path(__file__).parent))


def problems(N):
    from stiffopt.experiments import brachiation as bx
    out = {"brachiation swing (n 8, m 2, RK4, bounded)": bx.swing_problem(N=N)}
    try:
        import crocoddyl_peer as cp
        A, B, Q, R, x0 = cp.lq_matrices()
        out["LQ (n 8, m 2, Euler)"] = cp.lq_stiffopt(N, A, B, Q, R, x0)
        _, P = cp.pendulum_numbers()
        out["double pendulum (n 4, m 2, Euler)"] = cp.pendulum_stiffopt(N, P, False)
    except ImportError:
        pass
    return out


def breakdown(prob, repeats=20):
    data = prob.data()
    opts = traced_options(ilqr.ILQROptions(mu_init=1e-2))
    st = ilqr.jit_init(prob, data, initial_controls(prob, None), opts)
    parts = {
        "linearize": (jax.jit(ilqr.linearize, static_argnums=0), lambda: (prob, data, st.xs, st.us)),
        "quadratize": (jax.jit(ilqr.quadratize, static_argnums=0), lambda: (prob, data, st.xs, st.us)),
    }
    d = jax.jit(ilqr.derivatives, static_argnums=0)(prob, data, st.xs, st.us)
    parts["backward"] = (jax.jit(ilqr.backward_pass, static_argnums=0),
                         lambda: (prob, data, d, st.us, st.l, 1e-2))
    out = parts["backward"][0](*parts["backward"][1]())
    parts["forward"] = (jax.jit(ilqr.forward_pass, static_argnums=0),
                        lambda: (prob, data, st.xs, st.us, out[0], out[1], 1.0))
    parts["ilqr_step (all)"] = (ilqr.jit_step, lambda: (prob, data, st, opts))
    res = {}
    for name, (fn, args) in parts.items():
        a = args()
        jax.block_until_ready(fn(*a))
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*a))
            ts.append(time.perf_counter() - t0)
        res[name] = float(np.median(ts))
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--trace", default=None, help="write a jax.profiler trace of 5 steps here")
    a = ap.parse_args()
    rows = {}
    for name, prob in problems(a.N).items():
        rows[name] = breakdown(prob, a.repeats)
    parts = list(next(iter(rows.values())))
    print(f"time per part of one iteration, N = {a.N}, microseconds per node")
    print(f"{'problem':<44}" + "".join(f"{p:>17}" for p in parts))
    for name, r in rows.items():
        print(f"{name:<44}" + "".join(f"{1e6 * r[p] / a.N:17.2f}" for p in parts))
    if a.trace:
        prob = next(iter(problems(a.N).values()))
        data = prob.data()
        opts = traced_options(ilqr.ILQROptions(mu_init=1e-2))
        st = ilqr.jit_init(prob, data, initial_controls(prob, None), opts)
        st = ilqr.jit_step(prob, data, st, opts)
        with jax.profiler.trace(a.trace):
            for _ in range(5):
                st = ilqr.jit_step(prob, data, st, opts)
            jax.block_until_ready(st.cost)
        print(f"trace written to {a.trace}")
    return rows


if __name__ == "__main__":
    main()
