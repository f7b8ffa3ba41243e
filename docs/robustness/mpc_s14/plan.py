"""The study's multi-swing plan, saved once for the runs of explore.py (session 14)."""
import sys
import time

from stiffopt.experiments import robustness as R
from stiffopt.io import save_solution

t = time.time()
mp, sol = R.multiswing_plan(R.FULL["ms_dt"], R.FULL["ms_outer"])
print("plan", round(time.time() - t), "s", sol.cost, sol.status, sol.durations, flush=True)
save_solution(sys.argv[1], sol)
