"""Delayed-MPC variants of session 9 (docs/findings.md): the study plan once, then the
delayed MPC alone on the nominal robot and the 8 robots at +-1 %. Usage:
``PYTHONPATH=. python docs/robustness/multiswing_s9/delay_variants.py lead045``."""
import time, sys, json
import numpy as np
from stiffopt.experiments import robustness as R
from stiffopt.experiments import multiswing as ms
from stiffopt.mpc import MPCOptions
cfg = R.FULL
t0 = time.time()
mp, sol = R.multiswing_plan(cfg["ms_dt"], cfg["ms_outer"])
print("plan", sol.cost, time.time() - t0, flush=True)
pp = R.planning_params(mp.params, cfg["ms_grasp_weight"])
base = MPCOptions(max_iter=cfg["ms_max_iter"], max_outer=1, solver=ms.SOLVER_OPTIONS,
                  replan_before=tuple(cfg["ms_replan_before"]), reference="interpolate",
                  min_remaining=cfg["ms_min_remaining"])
delayed = base._replace(replan_before=tuple(cfg["ms_replan_before_delayed"]), lead=cfg["ms_lead"],
                        delay_clock="cpu")
variants = {"lead045": delayed._replace(lead=(0.6, 0.45, 0.45)),
            "iter10": delayed._replace(max_iter=10),
            "iter10_undelayed_instants": delayed._replace(max_iter=10, replan_before=tuple(cfg["ms_replan_before"]), lead=(0.3, 0.15, 0.15))}
which = sys.argv[1:] or list(variants)
pb = R._mismatched(mp.params, 0.01, 200, 10)
nom = R._mismatched(mp.params, 0.0, 1, 0)
out = {}
for name in which:
    o = variants[name]
    c = R._controller(mp, sol, o, True, params=pp)
    res = []
    for lab, batch, b in [("nominal", nom, 0)] + [("1%", pb, i) for i in range(8)]:
        c.reset(); n0 = len(c.replans)
        r = R.multiswing_event_run(mp, sol, c.policy, R._pick(batch, b))
        cpu = [x.cpu_s for x in c.replans[n0:]]
        res.append((lab, b, r["success"], r["grasped"], [round(1e3 * e, 2) for e in r["errors_m"]], round(1e3*float(np.median(cpu)), 0)))
        print(name, res[-1], round(time.time() - t0), flush=True)
    out[name] = res
    print(name, "1% success", sum(x[2] for x in res[1:]), "/8", flush=True)
print(json.dumps(out))
