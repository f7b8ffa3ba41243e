"""Fixed-time solves of box_clipping.py's cases (default options, max_iter 500 for the
pendulum, 200 else): status, iterations, J, time. PYTHONPATH picks the code version."""
import sys, time, json, os
from pathlib import Path
sys.path.insert(0, os.environ.get("BENCH", str(Path(__file__).resolve().parents[2] / "benchmarks")))
import numpy as np
import stiffopt as so
import box_clipping as bc
out = []
for name, prob, durations, guess in bc.cases(400):
    mi = 500 if "pendulum" in name else 200
    opts = so.ILQROptions(max_iter=mi)
    kw = {} if durations is None else {"durations": durations}
    g = guess if prob.num_phases > 1 or np.ndim(guess) else guess
    so.solve(prob, g, options=opts, **kw)
    t0 = time.perf_counter(); sol = so.solve(prob, g, options=opts, **kw); t = time.perf_counter() - t0
    print(f"{name:34s} {sol.status.name:16s} {sol.iterations:4d} {sol.cost:.9g} {t:.3f}s", flush=True)
    out.append(dict(name=name, status=sol.status.name, it=int(sol.iterations), J=float(sol.cost), t=t))
json.dump(out, open(sys.argv[1], "w"), indent=1)
