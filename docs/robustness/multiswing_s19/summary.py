"""Summary of multi-swing study parts (``benchmarks/robustness_parts.py run``): per level
and controller, k of n with the 95 % Wilson interval, the first bar off by more than 1 cm
over the failures, and the re-plan CPU times by phase (event / early against periodic).

    python docs/robustness/multiswing_s19/summary.py PARTS NAME ...   # PARTS/NAME.pkl
"""
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from robustness_parts import merge_multiswing  # noqa: E402

from stiffopt.montecarlo import success_interval  # noqa: E402

parts = [pickle.loads((Path(sys.argv[1]) / f"{n}.pkl").read_bytes()) for n in sys.argv[2:]]
res = merge_multiswing(parts)
m = res["multiswing"]
print("plan", m["plan"]["T_switch"], m["plan"]["J"], m["plan"]["status"])
print("batched (200): open loop", m["open_loop"], "feedback", m["feedback"],
      "time-based", m["feedback_time_based"])
for key in ("feedback_event", "mpc", "mpc_delayed"):
    for s, runs in zip(m["mismatch"], m["event_runs"][key]):
        k = sum(r["success"] for r in runs); n = len(runs)
        lo, hi = success_interval(k / n, n)
        first = [next(j for j, e in enumerate(r["errors_mm"]) if e > 10.0) for r in runs
                 if not r["success"]]
        miss = np.bincount(first, minlength=3)
        print(f"{key:14s} +-{100*s:g} %: {k}/{n} = {100*k/n:.1f} % ({100*lo:.0f}-{100*hi:.0f}); "
              f"first bar off by > 1 cm: 1/2/3: {miss.tolist()}")
print("nominal per part", [{k: v["grasped"] for k, v in nm.items()} for nm in m["nominal_per_part"]])
rp = [r for p in parts for r in p["_replans"]]
cpu = lambda xs: (f"{len(xs)}: CPU median {1e3*np.median(xs):.0f} ms, p95 {1e3*np.percentile(xs,95):.0f}, max {1e3*max(xs):.0f}" if xs else "0")
print("all", cpu([r.cpu_s for r in rp]))
for ph in (0, 1, 2):
    for per in (False, True):
        xs = [r.cpu_s for r in rp if r.phase == ph and r.periodic == per]
        late = sum(1 for r in rp if r.phase == ph and r.periodic == per and r.timed_out)
        print(f"phase {ph} {'periodic' if per else 'event/early'}: {cpu(xs)}; timed out {late}")
print("wall", [round(p["wall_s"]) for p in parts])
