"""Session 26: the study's delayed multi-swing MPC on the plan's grid or with a coarser
look-ahead (MPCController(lookahead_steps=...)), on the study's robots:

    python look.py PLAN LOOKAHEAD SPREADS FIRST COUNT

PLAN: the plan saved by docs/robustness/mpc_s14/plan.py; LOOKAHEAD: none, or the step counts
of swings 2 and 3 (e.g. 35,40); SPREADS: e.g. 0.01,0.02,0.05 (0.0: the nominal robot);
robots FIRST .. FIRST + COUNT - 1 of the study's 200 per level. Prints one line per robot,
the re-plans' CPU times per kind and a RESULT line per level; writes
look_LOOKAHEAD_SPREAD_FIRST.json (',' as '-') into the current folder."""
import sys, time, json
from pathlib import Path
import numpy as np
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "mpc_s14"))
from common import setup
from stiffopt.experiments import robustness as R, robustness_brachiation as B
from stiffopt.experiments.robustness_hopping import controller

plan, la, spreads, first, count = sys.argv[1], sys.argv[2], [float(v) for v in sys.argv[3].split(",")], int(sys.argv[4]), int(sys.argv[5])
look = None if la == "none" else (None,) + tuple(int(v) for v in la.split(","))
mp, sol, opts, delayed = setup(plan)
t0 = time.time()
c = controller(mp, sol, delayed, True, params=B.planning_params(mp.params, R.FULL["ms_grasp_weight"]),
               estimator=B.multiswing_estimator(mp), lookahead_steps=look)
print("warmup", round(time.time() - t0), "s", flush=True)
for spread in spreads:
    robots = B._mismatched(mp.params, spread, 200, int(round(1000 * spread))) if spread > 0 else B._mismatched(mp.params, 0.0, 1, 0)
    n_all = len(c.replans)
    ok, out = 0, []
    for b in range(first, first + count):
        c.reset(); n0 = len(c.replans)
        r = B.multiswing_event_run(mp, sol, c.policy, B._pick(robots, b))
        ok += r["success"]
        rp = c.replans[n0:]
        out.append({"robot": b, "success": r["success"], "errors_mm": [round(1e3 * e, 2) for e in r["errors_m"]]})
        print(spread, b, r["success"], out[-1]["errors_mm"], "ok", ok, flush=True)
    rp = c.replans[n_all:]
    for ph in (0, 1, 2):
        for per in (False, True):
            xs = [q.cpu_s for q in rp if q.phase == ph and q.periodic == per]
            to = sum(q.timed_out for q in rp if q.phase == ph and q.periodic == per)
            if xs:
                print(f"phase {ph} {'periodic' if per else 'event/early'}: n {len(xs)} CPU median {1e3*np.median(xs):.0f} p95 {1e3*np.percentile(xs,95):.0f} ms; timed out {to}")
    xs = [q.cpu_s for q in rp]
    print("RESULT", la, spread, first, count, "ok", ok, "cpu median", round(1e3 * np.median(xs), 1), "p95", round(1e3 * np.percentile(xs, 95), 1))
    json.dump(out, open(f"look_{la.replace(',', '-')}_{spread}_{first}.json", "w"))
