import sys, time
sys.path.insert(0, "/work/main/benchmarks")
import numpy as np, stiffopt as so
from suite import problems
sp = problems.acrobot()
prob = sp.stiffopt_problem()
opts = so.ILQROptions(max_iter=1000)
# continuation branch from T=3.0, 1% steps; compare to a 3.4% jump from each point
T = 3.0
sol = so.solve(prob, sp.guess, durations=np.array([T]), options=opts)
wT = 1.0
def J(s): return s.cost
print(f"{T:.4f} {sol.cost:.5f} {sol.status.name} {sol.iterations}")
branch = [(T, sol)]
for k in range(60):
    T2 = T * 1.01
    s2 = so.solve(prob, [np.asarray(u) for u in sol.u], durations=np.array([T2]), options=opts)
    jump = so.solve(prob, [np.asarray(u) for u in sol.u], durations=np.array([T*1.034]), options=opts)
    print(f"{T2:.4f} {s2.cost:.5f} {s2.status.name} {s2.iterations} | jump to {T*1.034:.4f}: {jump.cost:.5f} {jump.status.name} {jump.iterations}", flush=True)
    T, sol = T2, s2
