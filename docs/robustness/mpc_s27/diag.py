"""Session 27: why the delayed multi-swing MPC misses where the undelayed one catches.
The study's delayed controller (robustness.FULL) and two variants, on the robots the
study's delayed MPC missed in session 26 (docs/robustness/mpc_s26/look_none_*.json):

    python diag.py PLAN VARIANT SPREAD [failed|succeeded|all|FIRST:COUNT]

VARIANT: ``delayed`` (the study's), ``nolimit`` (the delayed one's leads and predicted
states, but no time limit and each plan applied at the end of its lead whatever its
compute: what the prediction alone costs), ``undelayed`` (the study's undelayed MPC),
``nolimit_nolead12`` (``nolimit`` with the periodic re-plans of swings 2 and 3 planned
from the measured state, as the undelayed MPC's: no ``period_lead_steps`` there), ``nolimit_early_undelayed`` (``nolimit`` with the undelayed MPC's early
re-plan of the swing-up: 4 s before the grasp, from the state 1.5 s ahead),
``delayed_nolead12`` (the study's delayed one with the periodic re-plans of swings 2 and 3
planned from the measured state, without a time limit, each applied once its CPU time has
passed), ``fixed`` (the study's delayed one, its periodic re-plans at fixed durations:
``period_budget=(5, 0)``), ``fixed_lead35`` (that, and the grasp re-plans 0.35 s ahead
instead of 0.2); session 28: ``pipelined`` (the study's delayed one with
``period_pipelined``: its periodic re-plans of swings 2 and 3, each 10 steps ahead, due
every 10 steps of request time instead of 10 steps after the newest plan starts) and
``nolimit_pipelined`` (that without the time limit and the delay), ``fixed_pipelined``
(``fixed`` with ``period_pipelined``, swings 2 and 3 every 10 steps from 5 steps ahead) and
``fixed_pipelined5`` (that every 5 steps from 5 steps ahead), ``fixed_pipelined10``
(``fixed`` with ``period_pipelined``: every 10 steps from 10 steps ahead), ``pipelined_cheap``
(``pipelined`` with cheaper timing re-plans: the quasi-Newton matrix reused,
``hessian_reuse=1000``, and no final re-solve, ``final_resolve=False``, as the hopping
study's).
Session 30: ``fixed_pipelined_lead3`` (``fixed_pipelined`` with swings 2 and 3 every 10 steps
from 3 steps ahead: the same rate, a third of the latency) and ``nolimit_lead3``
(``nolimit`` with swings 2 and 3 planned 3 steps ahead instead of 10: the latency alone,
deterministic), ``nolimit_fixed_lead3`` (``fixed_pipelined_lead3`` without the time limit
and the delay: what its re-plans give when they are on time) and ``fixed2_pipelined_lead3``
(``fixed_pipelined_lead3`` with two iterations per periodic re-plan instead of five, so that
they fit their limit), ``nolimit_fixed2_lead3`` (that without the limit and the delay) and
``fixed2_pipelined_lead4`` (``fixed2_pipelined_lead3`` 4 steps ahead: a limit of 25 ms).
Prints one line per robot and a RESULT line; writes diag_VARIANT_SPREAD_WHICH.json in the
current folder (this one in session 27, ../mpc_s29 in session 29, ../mpc_s30 in session 30)."""
import sys, time, json
from pathlib import Path
import numpy as np
here = Path(__file__).resolve().parent
sys.path.insert(0, str(here.parent / "mpc_s14"))
from common import setup
from stiffopt.experiments import robustness as R, robustness_brachiation as B
from stiffopt.experiments.robustness_hopping import controller

plan, variant, spread, which = sys.argv[1], sys.argv[2], float(sys.argv[3]), (sys.argv[4] if len(sys.argv) > 4 else "failed")
mp, sol, opts, delayed = setup(plan)
if which in ("failed", "succeeded", "all"):
    prev = []
    for first in (0, 100):
        prev += json.loads((here.parent / "mpc_s26" / f"look_none_{spread}_{first}.json").read_text())
    robots = [r["robot"] for r in prev if which == "all" or r["success"] == (which == "succeeded")]
else:
    a, n = (int(v) for v in which.split(":"))
    robots = list(range(a, a + n))
o, delay = {"delayed": (delayed, True), "nolimit": (delayed._replace(lead_budget=None), False),
            "undelayed": (opts, False),
            "nolimit_nolead12": (delayed._replace(lead_budget=None, period_lead_steps=(15, 0, 0)),
                                 False),
            "nolimit_early_undelayed": (delayed._replace(
                lead_budget=None, replan_before=opts.replan_before,
                lead=(opts.lead[0],) + tuple(delayed.lead[1:])), False),
            "delayed_nolead12": (delayed._replace(period_lead_steps=(15, 0, 0)), True),
            "fixed": (delayed._replace(period_budget=(5, 0)), True),
            "pipelined": (delayed._replace(period_pipelined=True), True),
            "nolimit_pipelined": (delayed._replace(lead_budget=None, period_pipelined=True),
                                  False),
            "fixed_pipelined": (delayed._replace(period_budget=(5, 0), period_pipelined=True,
                                                 period_lead_steps=(15, 5, 5)), True),
            "fixed_pipelined10": (delayed._replace(period_budget=(5, 0),
                                                   period_pipelined=True), True),
            "pipelined_cheap": (delayed._replace(period_pipelined=True, hessian_reuse=1000,
                                                 final_resolve=False), True),
            "fixed_pipelined5": (delayed._replace(
                period_budget=(5, 0), period_pipelined=True, period_lead_steps=(15, 5, 5),
                period_steps=(delayed.period_steps[0], 5, 5)), True),
            "fixed_pipelined_lead3": (delayed._replace(
                period_budget=(5, 0), period_pipelined=True, period_lead_steps=(15, 3, 3)), True),
            "nolimit_fixed_lead3": (delayed._replace(
                lead_budget=None, period_budget=(5, 0), period_pipelined=True,
                period_lead_steps=(15, 3, 3)), False),
            "fixed2_pipelined_lead3": (delayed._replace(
                period_budget=(2, 0), period_pipelined=True, period_lead_steps=(15, 3, 3)), True),
            "nolimit_fixed2_lead3": (delayed._replace(
                lead_budget=None, period_budget=(2, 0), period_pipelined=True,
                period_lead_steps=(15, 3, 3)), False),
            "fixed2_pipelined_lead4": (delayed._replace(
                period_budget=(2, 0), period_pipelined=True, period_lead_steps=(15, 4, 4)), True),
            "nolimit_lead3": (delayed._replace(lead_budget=None,
                                               period_lead_steps=(15, 3, 3)), False),
            "fixed_lead35": (delayed._replace(period_budget=(5, 0), lead=(2.5, 0.35, 0.35)), True)}[variant]
t0 = time.time()
c = controller(mp, sol, o, delay, params=B.planning_params(mp.params, R.FULL["ms_grasp_weight"]),
               estimator=B.multiswing_estimator(mp))
print("warmup", round(time.time() - t0), "s", flush=True)
pop = B._mismatched(mp.params, spread, 200, int(round(1000 * spread)))
ok, out = 0, []
for b in robots:
    c.reset(); n0 = len(c.replans); t1 = time.time()
    r = B.multiswing_event_run(mp, sol, c.policy, B._pick(pop, b))
    ok += r["success"]
    rp = c.replans[n0:]
    out.append({"robot": b, "success": r["success"], "errors_mm": [round(1e3 * e, 2) for e in r["errors_m"]],
                "replans": len(rp), "timed_out": int(sum(q.timed_out for q in rp)),
                "cpu_ms_median": round(1e3 * float(np.median([q.cpu_s for q in rp])), 1)})
    print(spread, b, r["success"], out[-1]["errors_mm"], "ok", ok, "of", len(out), round(time.time() - t1), "s", flush=True)
print("RESULT", variant, spread, which, "ok", ok, "of", len(out))
(Path.cwd() / f"diag_{variant}_{spread}_{which.replace(':', '-')}.json").write_text(json.dumps(out))
