"""Session 14: the multi-swing MPC planning with each robot's true parameters (oracle).

    python oracle.py PLAN [delayed] [scaled] SPREAD ROBOT [ROBOT ...]

``scaled``: the seven mechanical parameters (masses, inertias, frictions, spring constant)
divided by the geometric mean of their ratios to nominal, the direction the motion cannot
show (what the estimator returns, up to its error).

The study's options (robustness.multiswing_options), no estimator: before each robot's run
the controller's parameters are set to that robot's (with the study's grasp weights).
"""
import sys
import time

import numpy as np

from common import MECHANICAL, setup
from stiffopt.experiments import robustness as R
from stiffopt.temporal.variables import get_param, set_param

plan = sys.argv[1]
delayed = "delayed" in sys.argv[2:]
scaled = "scaled" in sys.argv[2:]
args = [a for a in sys.argv[2:] if a not in ("delayed", "scaled")]
spread, robots = float(args[0]), [int(a) for a in args[1:]]
cfg = R.FULL
mp, sol, opts, opts_d = setup(plan)
t0 = time.time()
c = R._controller(mp, sol, opts_d if delayed else opts, delayed,
                  params=R.planning_params(mp.params, cfg["ms_grasp_weight"]))
print(f"warmup {time.time() - t0:.0f} s", flush=True)
pb = R._mismatched(mp.params, spread, 200, int(round(1000 * spread)))
for b in robots:
    robot = R._pick(pb, b)
    plan_robot = robot
    if scaled:
        g = np.exp(np.mean([np.log(float(get_param(robot, p)) / float(get_param(mp.params, p)))
                            for p in MECHANICAL]))
        for p in MECHANICAL:
            plan_robot = set_param(plan_robot, p, get_param(robot, p) / g)
        plan_robot = R._with_flipped(plan_robot)
        print(f"robot {b}: common factor {g:.5f}", flush=True)
    c.params = R.planning_params(plan_robot, cfg["ms_grasp_weight"])
    c.reset()
    r = R.multiswing_event_run(mp, sol, c.policy, robot)
    print(f"oracle {'delayed' if delayed else ''} {'scaled' if scaled else ''} spread {spread} robot {b}: {r['grasped']} grasps "
          f"{[round(1e3 * e, 1) for e in r['errors_m']]} mm", flush=True)
