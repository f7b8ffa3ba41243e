"""Session 14: adaptive multi-swing MPC variants on the study's robots.

    python explore.py PLAN NAME [delayed] SPREAD FIRST COUNT

PLAN: a solution saved by plan.py; NAME: a key of CONF (changes to the study's options,
robustness.multiswing_options; ``law``: the plan's time-indexed law, no re-plans); robots
FIRST .. FIRST + COUNT - 1 of the study's 200 at SPREAD (seed round(1000 SPREAD)), after
one nominal run. Prints one line per robot and a RESULT line; with EXPLORE_OUT=FILE also
writes the runs as JSON.
"""
import json
import os
import sys
import time

from common import setup
from stiffopt.experiments import robustness as R
from stiffopt.mpc import replan_summary

plan, name = sys.argv[1], sys.argv[2]
delayed = "delayed" in sys.argv[3:]
spread, first, count = (float(sys.argv[-3]), int(sys.argv[-2]), int(sys.argv[-1]))
cfg = R.FULL
CONF = {
    "study": {},
    # the study's configuration up to session 15 (no early re-plan; session 16 added it)
    "study15": {"replan_before": (), "lead": (0.6, 0.2, 0.2) if delayed else None},
    "law": {},
    "up24": {"period_steps": ((30, 2.4), 10, 10)},
    "up36": {"period_steps": ((30, 3.6), 10, 10)},
    "up24p20": {"period_steps": ((20, 2.4), 10, 10)},
    "g10": {"max_iter": 10},
    # session 15: one early re-plan of the whole remaining movement, 4 s before the planned
    # grasp of bar 1 (10 ms steps), planned from the state 1.5 s ahead
    "early40": {"replan_before": ((0, 4.0, 400),), "lead": (1.5, 0.2, 0.2)},
    # session 16: the same early re-plan with a budget of its own (100 iterations per inner
    # solve, 4 outer steps) instead of a grasp re-plan's (20, 1)
    "early40c": {"replan_before": ((0, 4.0, 400, 100, 4),), "lead": (1.5, 0.2, 0.2)},
    # and with 40 iterations and 2 outer steps, to be computed within its 1.5 s lead
    "early40d": {"replan_before": ((0, 4.0, 400, 40, 2),), "lead": (1.5, 0.2, 0.2)},
    # and with every delayed re-plan's lead above its CPU time's 95th percentile in the
    # early40d runs (the early re-plan 4.5 s before the grasp, 2 s ahead; the grasp of bar 1
    # 0.3 s ahead; the kept-grid re-plans 25 / 15 / 10 steps ahead)
    "early45r": {"replan_before": ((0, 4.5, 450, 40, 2),), "lead": (2.0, 0.3, 0.2),
                 "period_lead_steps": (25, 15, 10)},
    # session 17: every delayed re-plan stops once its CPU time reaches 0.7 of its lead
    # (MPCOptions.lead_budget, polled within the inner solves), with the best iterate so far
    "study15l": {"replan_before": (), "lead": (0.6, 0.2, 0.2) if delayed else None,
                 "lead_budget": 0.7},
    "early40dl": {"replan_before": ((0, 4.0, 400, 40, 2),), "lead": (1.5, 0.2, 0.2),
                  "lead_budget": 0.7},
    "early40cl": {"replan_before": ((0, 4.0, 400, 100, 4),), "lead": (1.5, 0.2, 0.2),
                  "lead_budget": 0.7},
    # the early re-plan 5 s before the grasp of bar 1, planned from the state 2.5 s ahead
    # (the instant early40c plans from) with 100 iterations and 4 timing steps, limited to
    # 0.7 of its lead (1.75 s)
    "early50dl": {"replan_before": ((0, 5.0, 400, 100, 4),), "lead": (2.5, 0.2, 0.2),
                  "lead_budget": 0.7},
    # session 20: the study's configuration, each re-plan's final gains regularized at 0.1
    # of the curvature of Q_uu (ILQROptions.gains_mu): a cut grasp re-plan's unregularized
    # gains (up to 2000 at its few unclamped steps) made the nominal robot's controls chatter
    "gmu10": {"solver": R.ms.SOLVER_OPTIONS._replace(gains_mu=0.1)},
    "gmu01": {"solver": R.ms.SOLVER_OPTIONS._replace(gains_mu=0.01)},
}
mp, sol, opts, opts_d = setup(plan)
o = (opts_d if delayed else opts)._replace(**CONF[name])
t0 = time.time()
if name == "law":    # the plan's time-indexed law through the same simulator (no re-plans)
    c = R._law_only(mp, sol, o.reference)
else:
    c = R._controller(mp, sol, o, delayed,
                      params=R.planning_params(mp.params, cfg["ms_grasp_weight"]),
                      estimator=R.multiswing_estimator(mp) if cfg["ms_estimate"] else None)
print(f"warmup {time.time() - t0:.0f} s", flush=True)
pb = R._mismatched(mp.params, spread, 200, int(round(1000 * spread)))
nominal = R._mismatched(mp.params, 0.0, 1, 0)
ok, runs = [], []
t0 = time.time()
for b in [-1] + list(range(first, first + count)):
    c.reset()
    k0 = len(c.replans)
    r = R.multiswing_event_run(mp, sol, c.policy, R._pick(nominal if b < 0 else pb, max(b, 0)))
    if b >= 0:
        ok.append(bool(r["success"]))
    mine = c.replans[k0:]
    # a delayed re-plan is late where its CPU time exceeded its lead: it then took over
    # after the instant it planned from (session 16)
    late = [q for q in mine if delayed and q.cpu_s > q.lead]
    cut = [q for q in mine if getattr(q, "timed_out", False)]
    runs.append({"robot": b, "success": bool(r["success"]), "grasped": r["grasped"],
                 "errors_mm": [1e3 * e for e in r["errors_m"]], "late": len(late),
                 "late_phase0": sum(q.phase == 0 for q in late), "timed_out": len(cut),
                 "early_cpu_ms": [1e3 * q.cpu_s for q in mine if q.phase == 0 and not q.periodic]})
    print(f"{name} {'delayed' if delayed else ''} robot {b} {r['grasped']} grasps "
          f"{[round(1e3 * e, 1) for e in r['errors_m']]} mm replans {len(mine)}"
          + (f" late {len(late)} (swing-up {runs[-1]['late_phase0']}) cut {len(cut)}"
             if delayed else ""),
          flush=True)
s = replan_summary(c.replans)
times = (f"cpu median {s['cpu_median']:.0f} p95 {s['cpu_p95']:.0f} wall median "
         f"{s['median']:.0f}" if s["count"] else "")
print(f"RESULT {name} delayed={delayed} spread={spread} robots {first}-{first + count - 1}: "
      f"{sum(ok)} of {count}; replans {s['count']} {times}; {time.time() - t0:.0f} s", flush=True)
for j in range(3):
    for per in (False, True):
        rs = [r for r in c.replans if r.phase == j and r.periodic == per]
        if rs:
            q = replan_summary(rs)
            print(f"  phase {j} {'periodic' if per else 'event/before'}: {q['count']} re-plans, "
                  f"cpu median {q['cpu_median']:.0f} p95 {q['cpu_p95']:.0f} ms", flush=True)
out = os.environ.get("EXPLORE_OUT")
if out:     # the runs (robot -1: the nominal one) and the re-plan times, as JSON
    with open(out, "w") as f:
        json.dump({"config": name, "delayed": delayed, "spread": spread, "first": first,
                   "count": count, "successes": sum(ok), "runs": runs,
                   "replan_ms": s, "options": (opts_d if delayed else opts)._replace(
                       **{**CONF[name], "solver": None})._asdict(),
                   "solver": (opts_d if delayed else opts)._replace(**CONF[name]).solver._asdict()}, f, indent=1, default=str)
