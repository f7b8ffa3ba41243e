"""Session 18: the CPU time of the pieces of each re-plan of the study's delayed multi-swing
MPC, nominal robot, three runs; then the outer derivative times its deadlines measured.

    PYTHONPATH=<repo> python docs/robustness/mpc_s18/breakdown.py PLAN    (from the repo root)

PLAN: a solution saved by docs/robustness/mpc_s14/plan.py. The pieces run asynchronously
(JAX dispatch), so a piece's time is counted where its result is first waited for: the
first outer derivatives (with the exact Hessian) mostly outside every timer here until
``temporal.loop.Deadline.timed`` waits for them.
"""
import sys, time, collections
sys.path.insert(0, "docs/robustness/mpc_s14")
import numpy as np
from common import setup
from stiffopt.experiments import robustness as R
import stiffopt.mpc as M
import stiffopt.temporal.loop as L
import stiffopt.temporal.solve as S
import stiffopt.estimation as E

plan = sys.argv[1]
mp, sol, opts, opts_d = setup(plan)
est = R.multiswing_estimator(mp)
c = R._controller(mp, sol, opts_d, True, params=R.planning_params(mp.params, R.FULL["ms_grasp_weight"]), estimator=est)
acc = collections.defaultdict(float)
def timed(obj, name, key):
    f = getattr(obj, name)
    def w(*a, **k):
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[key] += time.process_time() - t
    setattr(obj, name, w)
timed(type(est), "update", "estimator")
timed(M.MPCController, "_predict", "predict")
timed(M.MPCController, "_warm", "warm")
timed(M, "closed_loop_controls", "warm_rollouts")
timed(L, "first_inner_solve", "first_inner")
timed(L, "start", "start_derivs")
timed(L, "outer_step", "outer_step")
timed(L, "jit_outer_derivatives", "derivs_in_step")
timed(S, "final_solve", "final_solve")
timed(S, "make_solution", "make_solution")
nominal = R._mismatched(mp.params, 0.0, 1, 0)
for rep in range(3):
    c.reset(); k0 = len(c.replans)
    orig = M.MPCController.replan
    rows = []
    def rp(self, *a, **k):
        acc.clear()
        r = orig(self, *a, **k)
        rows.append((r, dict(acc)))
        return r
    M.MPCController.replan = rp
    r = R.multiswing_event_run(mp, sol, c.policy, R._pick(nominal, 0))
    M.MPCController.replan = orig
    print("run", rep, r["grasped"], [round(1e3 * e, 1) for e in r["errors_m"]])
    for q, a in rows:
        print(f"  ph {q.phase} per {int(q.periodic)} lead {q.lead*1e3:.0f} cpu {q.cpu_s*1e3:.0f} cut {int(q.timed_out)} | " +
              " ".join(f"{k} {v*1e3:.0f}" for k, v in a.items()), flush=True)
print("measured outer derivative times [ms] per (phase, steps, max_iter, max_outer):")
for k, v in c._deadline_costs.items():
    print(" ", k, {a: round(1e3 * b, 1) for a, b in v.items()})
