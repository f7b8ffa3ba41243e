"""Hopping study parts (``benchmarks/robustness_parts.py run NAME hopping ...``) side by side
(session 22): pushes recovered per controller and the maps, the uneven-ground runs, and the
re-plans' CPU times and how many reused the timing Hessian:

    python docs/robustness/mpc_s22/hopcmp.py PARTS:NAME ...     # PARTS/NAME.pkl
"""
import pickle, sys
from pathlib import Path
import numpy as np
def load(d, n): return pickle.loads((Path(d) / f"{n}.pkl").read_bytes())
for d, n in [a.split(":") for a in sys.argv[1:]]:
    p = load(d, n); h = p["hopping"]; rp = p["_replans"]
    mp = {k: int(np.sum(h[f"map_{k}"])) for k in ("feedback", "mpc", "mpc_delayed")}
    cpu = np.array([r.cpu_s for r in rp]) * 1e3
    ru = sum(getattr(r, "hessian_reused", False) for r in rp)
    costs = [r.cost for r in rp]
    print(f"{n}: pushes {mp}  maps {[np.asarray(h[f'map_{k}']).astype(int).tolist() for k in ('mpc','mpc_delayed')]}")
    print(f"   uneven {[ (k, v['hops'], v['fell']) for k, v in h['uneven'].items()]}")
    print(f"   re-plans {len(rp)}, reused {ru}, CPU median {np.median(cpu):.1f} p95 {np.percentile(cpu,95):.1f} max {cpu.max():.0f} ms; wall median {1e3*np.median([r.compute_s for r in rp]):.1f}")
