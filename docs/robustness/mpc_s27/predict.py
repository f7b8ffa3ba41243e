"""Session 27: how far the state a re-plan planned from (predicted ``lead`` ahead) is from
the state the robot is in when that plan takes over, one robot, the study's delayed MPC
without its time limit (diag.py's ``nolimit``, deterministic):

    python predict.py PLAN SPREAD ROBOT

Prints, per applied plan with a lead, its phase and kind, the lead, the clock offset at
take-over and the state error there (against the plan's state at that offset) (joint angles [mrad], velocities [mrad/s]) and the
gripper's position error [mm]."""
import sys
from pathlib import Path
import jax.numpy as jnp
import numpy as np
here = Path(__file__).resolve().parent
sys.path.insert(0, str(here.parent / "mpc_s14"))
from common import setup
from stiffopt.experiments import multiswing as ms, robustness as R, robustness_brachiation as B
from stiffopt.experiments.robustness_hopping import controller
from stiffopt.models import brachiator as br
from stiffopt.shortened import interp_states

plan, spread, robot = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
mp, sol, opts, delayed = setup(plan)
c = controller(mp, sol, delayed._replace(lead_budget=None), False,
               params=B.planning_params(mp.params, R.FULL["ms_grasp_weight"]),
               estimator=B.multiswing_estimator(mp))
pop = B._mismatched(mp.params, spread, 200, int(round(1000 * spread))) if spread > 0 else mp.params
truth = B._pick(pop, robot) if spread > 0 else mp.params
rows, seen = [], set()
pol = c.policy
def policy(j, t, x):
    u = pol(j, t, x)
    a = c._active
    if a.record is not None and id(a) not in seen and a.record.lead > 0:
        seen.add(id(a))
        tt = np.asarray(a.sol.t[0]) - float(a.sol.t[0][0])      # the plan's state at take-over
        x0 = interp_states(t - a.t0, tt, np.asarray(a.sol.x[0]))
        e = np.asarray(x) - x0
        p = truth[ms.ROBOT_OF_PHASE[j]]
        g = np.asarray(br.gripper(jnp.asarray(x), p))[:2] - np.asarray(br.gripper(jnp.asarray(x0), p))[:2]
        rows.append((j, a.record.periodic, a.record.lead, t - a.t0, 1e3 * np.abs(e[:2]).max(),
                     1e3 * np.abs(e[2:4]).max(), 1e3 * np.hypot(*g)))
    return u
c.reset()
r = B.multiswing_event_run(mp, sol, policy, truth)
print("success", r["success"], [round(1e3 * e, 2) for e in r["errors_m"]])
print("phase periodic lead_ms offset_ms q_err_mrad dq_err_mrad_s gripper_mm")
for row in rows:
    print(row[0], row[1], f"{1e3 * row[2]:.1f} {1e3 * row[3]:.2f} {row[4]:.2f} {row[5]:.1f} {row[6]:.2f}")
