"""Session 17: the delayed multi-swing MPC on the nominal robot, one line per re-plan.

    PYTHONPATH=<repo>:<repo>/docs/robustness/mpc_s14 \
        python docs/robustness/mpc_s17/nominal_replans.py PLAN NAME LEAD_BUDGET RUNS [log]

PLAN: a solution saved by mpc_s14/plan.py; NAME: ``early40d`` (the early re-plan 4 s before
the grasp of bar 1, 40 iterations, 2 timing steps, 1.5 s lead) or ``study15`` (none);
LEAD_BUDGET: a fraction of each re-plan's lead, or ``none``; RUNS: nominal runs in a row
after the warm-up; ``log``: print every compilation after the warm-up (jax_log_compiles),
to see what a timed re-plan compiles on its first stop.
"""
import sys

import jax
from common import setup
from stiffopt.experiments import robustness as R

plan, name, lb, runs = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
CONF = {"early40d": {"replan_before": ((0, 4.0, 400, 40, 2),), "lead": (1.5, 0.2, 0.2)},
        "study15": {"replan_before": (), "lead": (0.6, 0.2, 0.2)}}
mp, sol, opts, opts_d = setup(plan)
o = opts_d._replace(**CONF[name], lead_budget=None if lb == "none" else float(lb))
c = R._controller(mp, sol, o, True, params=R.planning_params(mp.params, R.FULL["ms_grasp_weight"]),
                  estimator=R.multiswing_estimator(mp) if R.FULL["ms_estimate"] else None)
nominal = R._mismatched(mp.params, 0.0, 1, 0)
if "log" in sys.argv[5:]:
    jax.config.update("jax_log_compiles", True)
for rep in range(runs):
    c.reset()
    k0 = len(c.replans)
    r = R.multiswing_event_run(mp, sol, c.policy, R._pick(nominal, 0))
    print("run", rep, r["grasped"], [round(1e3 * e, 1) for e in r["errors_m"]], flush=True)
    for q in c.replans[k0:]:
        print(f"  phase {q.phase} periodic {int(q.periodic)} t {q.t_in_phase:.3f} lead "
              f"{q.lead:.3f} cpu {q.cpu_s:.3f} timed_out {int(q.timed_out)} {q.status.name} "
              f"J {q.cost:.4g} warm {q.warm_cost:.4g} applied "
              f"{None if q.applied_at is None else round(q.applied_at, 3)}", flush=True)
