"""Session 16: the single swing (+-5 %) under the adaptive MPC (parameters estimated online).

    python swing_adaptive.py COUNT [MIN_SAMPLES]

The study's single swing (N = 200, seed 7, robots 0 .. COUNT-1 of its 200 draws at +-5 %,
the event-based simulator of ``robustness.swing_run``): the time-indexed law, the study's
MPC (re-plans every 0.1 s on the nominal model, 5 iterations / 1 timing step) and the same
MPC with the nine perturbed parameters estimated from the measured motion before each
re-plan (:class:`stiffopt.estimation.ParameterEstimator`, ``MIN_SAMPLES`` transitions
before the first estimate, default 100), without the compute delay. Prints one line per controller and a JSON line; with SWING_OUT=FILE also writes it.
"""
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from stiffopt.estimation import ParameterEstimator
from stiffopt.experiments import multiswing as ms
from stiffopt.experiments import robustness as R
from stiffopt.problems import brachiation as bx
from stiffopt.montecarlo import sample_parameters
from stiffopt.mpc import MPCController, MPCOptions, replan_summary

count = int(sys.argv[1])
min_samples = int(sys.argv[2]) if len(sys.argv) > 2 else 100
prob, sol = R.swing_plan(200)
p = prob.params
pb, _ = sample_parameters({"robot": p["robot"], "act": p["act"]},
                          {k: 0.05 for k in ms.ROBUST_SPREAD}, 200, 7)    # swing_study's draws
nominal = jax.tree_util.tree_map(
    lambda a: jnp.broadcast_to(jnp.asarray(a, float), (200,) + jnp.shape(a)), p)
params_b = {**nominal, "robot": pb["robot"], "act": pb["act"]}
opts = MPCOptions(max_iter=5, max_outer=1, replan_period=0.1, solver=bx.SOLVER_OPTIONS)
out = {"count": count, "min_samples": min_samples, "plan_T": sol.final_time}
for name, delay, adaptive in (("law", False, False), ("mpc", False, False),
                              ("adaptive", False, True)):
    t0 = time.time()
    if name == "law":
        c = R._law_only(prob, sol)
    else:
        est = ParameterEstimator(prob, ms.ROBUST_SPREAD, window=300, iterations=1,
                                 min_samples=min_samples) if adaptive else None
        c = MPCController(prob, sol, opts._replace(apply_delay=delay, delay_clock="cpu"),
                          estimator=est)
        c.warmup()
    ok = []
    for b in range(count):
        ok.append(bool(R.swing_run(prob, sol, c, R._pick(params_b, b))["grasped"]))
    s = replan_summary(c.replans)
    out[name] = {"grasped": ok, "rate": float(np.mean(ok)),
                 "cpu_median_ms": s.get("cpu_median"), "cpu_p95_ms": s.get("cpu_p95")}
    print(f"{name}: {sum(ok)} of {count}; re-plans {s['count']}"
          + (f" cpu median {s['cpu_median']:.0f} ms" if s["count"] else "")
          + f"; {time.time() - t0:.0f} s", flush=True)
print(json.dumps(out), flush=True)
if os.environ.get("SWING_OUT"):
    with open(os.environ["SWING_OUT"], "w") as f:
        json.dump(out, f, indent=1)
