import sys, time, json
import numpy as np
from stiffopt.experiments import robustness as R, multiswing as ms
from stiffopt.io import load
from stiffopt.mpc import MPCOptions, replan_summary
cfg = R.FULL
sol = load("/tmp/s10/plan")
mp = ms.multiswing_problem(0.01, ms.W_Q)
name = sys.argv[1]; delayed = "delayed" in sys.argv[2:]; spread = float(sys.argv[3]) if len(sys.argv) > 3 else 0.01
n = int(sys.argv[4]) if len(sys.argv) > 4 else 8
base = MPCOptions(max_iter=cfg["ms_max_iter"], max_outer=1, replan_period=None, solver=ms.SOLVER_OPTIONS,
                  replan_before=tuple(cfg["ms_replan_before"]), reference="interpolate",
                  min_remaining=cfg["ms_min_remaining"])
if delayed:
    base = base._replace(replan_before=tuple(cfg["ms_replan_before_delayed"]), lead=cfg["ms_lead"], delay_clock="cpu")
CONF = {
 "base": {},
 "late": {"replan_before": base.replan_before + ((1, 0.2), (1, 0.1), (2, 0.2), (2, 0.1))},
 "late2": {"replan_before": base.replan_before + ((1, 0.6), (1, 0.2), (2, 0.6), (2, 0.2))},
 "it10": {"max_iter": 10},
 "it10late": {"max_iter": 10, "replan_before": base.replan_before + ((1, 0.2), (1, 0.1), (2, 0.2), (2, 0.1))},
 "period": {"replan_period": 0.1},
 "it30": {"max_iter": 30},
 "pfix5": {"replan_period": 0.1, "period_budget": (5, 0)},
 "pfix5s": {"replan_period": (None, 0.1, 0.1), "period_budget": (5, 0)},
 "pfix3": {"replan_period": 0.1, "period_budget": (3, 0)},
 "pt5": {"replan_period": 0.1, "period_budget": (5, 1)},
 "sfix5": {"period_steps": (None, 10, 10), "period_budget": (5, 0), "replan_before": base.replan_before[:2]},
 "st5": {"period_steps": (None, 10, 10), "period_budget": (5, 1), "replan_before": base.replan_before[:2]},
 "sfix10": {"period_steps": (None, 10, 10), "period_budget": (10, 0), "replan_before": base.replan_before[:2]},
 "sfix5b": {"period_steps": (None, 5, 5), "period_budget": (5, 0), "replan_before": base.replan_before[:2]},
 "st5w": {"period_steps": ((10, 1.2), 10, 10), "period_budget": (5, 1), "replan_before": ()},
 "st10w": {"period_steps": ((10, 1.2), 10, 10), "period_budget": (10, 1), "replan_before": ()},
 "st5d": {"period_steps": (None, 10, 10), "period_budget": (5, 1), "lead": (0.6, 0.0, 0.0)},
 "st5d2": {"period_steps": (None, 10, 10), "period_budget": (5, 1)},
 "st5dw": {"period_steps": ((30, 1.2), 10, 10), "period_budget": (5, 1), "replan_before": ()},
 "st5w2": {"period_steps": ((30, 1.2), 10, 10), "period_budget": (5, 1), "replan_before": ()},
 "pfix5f": {"replan_period": 0.05, "period_budget": (5, 0)},
}
if "nofinal" in sys.argv[2:]:
    import stiffopt.temporal.solve as S
    f0 = S.final_solve
    S.final_solve = lambda *a, **k: f0(*a, **{**k, "resolve": False})
    name2 = name + "+nofinal"
else:
    name2 = name
opts = base._replace(**CONF[name])
c = R._controller(mp, sol, opts, delayed, params=R.planning_params(mp.params, cfg["ms_grasp_weight"]))
pb = R._mismatched(mp.params, spread, 200, int(round(1000 * spread)))
nominal = R._mismatched(mp.params, 0.0, 1, 0)
res = []
t0 = time.time()
for b in range(-1, n):
    c.reset(); k0 = len(c.replans)
    r = R.multiswing_event_run(mp, sol, c.policy, R._pick(nominal if b < 0 else pb, max(b, 0)))
    res.append(r["success"] if b >= 0 else None)
    print(f"{name} {'delayed' if delayed else ''} robot {b} {r['grasped']} grasps {[round(1e3*e,1) for e in r['errors_m']]} mm  replans {len(c.replans)-k0}", flush=True)
s = replan_summary(c.replans)
print(f"RESULT {name2} delayed={delayed} spread={spread}: {sum(res[1:])} of {n}; replans cpu median {s['cpu_median']:.0f} p95 {s['cpu_p95']:.0f} wall median {s['median']:.0f}; {time.time()-t0:.0f} s")
