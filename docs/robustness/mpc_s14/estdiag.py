"""Session 14: how the adaptive multi-swing MPC's estimate evolves on one robot.

    python estdiag.py PLAN SPREAD ITERATIONS WINDOW ROBOT [ROBOT ...]

Undelayed MPC with the study's options and the estimator of
robustness.multiswing_estimator(mp, WINDOW, ITERATIONS); after each robot's run, per update:
the samples, and each parameter's estimate / truth (relative to the geometric mean of
that ratio over the seven mechanical parameters, the direction the motion cannot show).
"""
import sys
import time

import numpy as np

from common import MECHANICAL, setup
from stiffopt.experiments import robustness as R
from stiffopt.temporal.variables import get_param

plan, spread, iters, window = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
robots = [int(a) for a in sys.argv[5:]]
cfg = R.FULL
mp, sol, opts, _ = setup(plan)
est = R.multiswing_estimator(mp, window=window, iterations=iters)
t0 = time.time()
c = R._controller(mp, sol, opts, False, params=R.planning_params(mp.params, cfg["ms_grasp_weight"]),
                  estimator=est)
print(f"warmup {time.time() - t0:.0f} s", flush=True)
pb = R._mismatched(mp.params, spread, 200, int(round(1000 * spread)))
paths = est.paths
for b in robots:
    robot = R._pick(pb, b)
    true = np.array([float(get_param(robot, p)) / float(get_param(mp.params, p)) for p in paths])
    c.reset()
    r = R.multiswing_event_run(mp, sol, c.policy, robot)
    print(f"iters {iters} window {window} spread {spread} robot {b}: {r['grasped']} grasps "
          f"{[round(1e3 * e, 1) for e in r['errors_m']]} mm; paths {paths}; true ratios "
          f"{np.round(true, 4).tolist()}", flush=True)
    mech = [i for i, p in enumerate(paths) if p in MECHANICAL]
    for n, e in est.estimates:
        q = np.array([e[p] for p in paths]) / true
        q[mech] /= np.exp(np.mean(np.log(q[mech])))
        print(f"  samples {n:5d}: worst rel. error {np.max(np.abs(q - 1)):.4f} "
              f"{np.round(q - 1, 4).tolist()}", flush=True)
