import time, pickle
from stiffopt.experiments import robustness as R
t=time.time()
mp, sol = R.multiswing_plan(0.01, R.FULL["ms_outer"])
print("plan", time.time()-t, sol.cost, sol.status, sol.durations)
from stiffopt.io import save_solution
save_solution("/tmp/s10/plan", sol)
