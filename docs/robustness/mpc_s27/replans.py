"""Session 27: where a delayed multi-swing re-plan's CPU time goes, one robot:

    python replans.py PLAN VARIANT SPREAD ROBOT

VARIANT as diag.py. Prints every re-plan (phase, kind, lead, CPU ms, the estimator's
share, timed out, outer iterations, status) and writes replans_VARIANT_SPREAD_ROBOT.json."""
import sys, time, json
from pathlib import Path
import numpy as np
here = Path(__file__).resolve().parent
sys.path.insert(0, str(here.parent / "mpc_s14"))
from common import setup
from stiffopt.experiments import robustness as R, robustness_brachiation as B
from stiffopt.experiments.robustness_hopping import controller

plan, variant, spread, robot = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
mp, sol, opts, delayed = setup(plan)
o, delay = {"delayed": (delayed, True), "nolimit": (delayed._replace(lead_budget=None), False),
            "undelayed": (opts, False)}[variant]
est = B.multiswing_estimator(mp)
c = controller(mp, sol, o, delay, params=B.planning_params(mp.params, R.FULL["ms_grasp_weight"]),
               estimator=est)
fit = []
upd = est.update
def timed(*a, **k):
    c0 = time.process_time(); r = upd(*a, **k); fit.append(time.process_time() - c0); return r
est.update = timed
pop = B._mismatched(mp.params, spread, 200, int(round(1000 * spread)))
c.reset(); fit.clear()
r = B.multiswing_event_run(mp, sol, c.policy, B._pick(pop, robot))
print("success", r["success"], [round(1e3 * e, 2) for e in r["errors_m"]])
out = []
for q, f in zip(c.replans, fit):
    out.append({"phase": q.phase, "periodic": q.periodic, "t": round(q.t_in_phase, 4), "lead_ms": round(1e3 * q.lead, 1),
                "cpu_ms": round(1e3 * q.cpu_s, 1), "fit_ms": round(1e3 * f, 1), "timed_out": q.timed_out,
                "status": q.status.name, "cost": float(q.cost), "warm_cost": float(q.warm_cost)})
    print(out[-1])
(here / f"replans_{variant}_{spread}_{robot}.json").write_text(json.dumps({"run": {"success": r["success"], "errors_mm": [round(1e3 * e, 2) for e in r["errors_m"]]}, "replans": out}))
