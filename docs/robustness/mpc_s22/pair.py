"""Paired comparison of two multi-swing parts of the delayed MPC (session 22) on the same
robots, with session 19's run of those robots (parts m1, m2), and their re-plan CPU times
by phase (event / early against periodic), time-limited and Hessian-reusing counts:

    python docs/robustness/mpc_s22/pair.py NEW_PARTS A B OLD_PARTS
"""
import pickle, sys
from pathlib import Path
import numpy as np
def load(d, n): return pickle.loads((Path(d) / f"{n}.pkl").read_bytes())
def runs(p, key="mpc_delayed"):
    m = p["multiswing"]
    return {float(s): r for s, r in zip(m["mismatch"], m["event_runs"][key])}
A = runs(load(sys.argv[1], sys.argv[2])); B = runs(load(sys.argv[1], sys.argv[3]))
old = {}
for n in ("m1", "m2"):
    old.update(runs(load(sys.argv[4], n)))
for s in sorted(A):
    a = np.array([r["success"] for r in A[s]]); b = np.array([r["success"] for r in B[s]])
    o = np.array([r["success"] for r in old[s]])[:len(a)]
    print(f"+-{100*s:g} %: {sys.argv[2]} {a.sum()}/{len(a)}  {sys.argv[3]} {b.sum()}/{len(b)}  session19 {o.sum()}/{len(o)}; "
          f"only {sys.argv[2]} {np.sum(a & ~b)}, only {sys.argv[3]} {np.sum(b & ~a)}; vs s19: A-only {np.sum(a&~o)} s19-only {np.sum(o&~a)}")
for name in sys.argv[2:4]:
    rp = load(sys.argv[1], name)["_replans"]
    for ph in (0, 1, 2):
        for per in (False, True):
            xs = [r.cpu_s for r in rp if r.phase == ph and r.periodic == per]
            to = sum(1 for r in rp if r.phase == ph and r.periodic == per and r.timed_out)
            ru = sum(1 for r in rp if r.phase == ph and r.periodic == per and getattr(r, "hessian_reused", False))
            if xs: print(f"{name} phase {ph} {'periodic' if per else 'event/early'}: n {len(xs)} CPU median {1e3*np.median(xs):.0f} ms p95 {1e3*np.percentile(xs,95):.0f}; timed out {to}; reused {ru}")
    xs = [r.cpu_s for r in rp]; print(name, "all: median", round(1e3*np.median(xs)), "p95", round(1e3*np.percentile(xs, 95)))
