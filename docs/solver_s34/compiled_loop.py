import sys, time
sys.path.insert(0, "/work/main/benchmarks")
import numpy as np, jax, jax.numpy as jnp, stiffopt as so
from stiffopt.temporal import loop as L
from stiffopt.temporal.options import resolve
from stiffopt.solver import traced_options, initial_controls
from suite import problems, swing
names = sys.argv[1:]
cases = {sp.name: (sp.stiffopt_problem(), sp.guess) for sp in problems.all_problems() if sp.free_time}
for ds, dt in swing.TASKS:
    cases[swing.task_name(ds, dt, 400)] = (swing.stiffopt_problem(ds, dt, 400), swing.GUESS)
jl = jax.jit(L.outer_loop, static_argnums=(0, 1, 2))
for name in names:
    prob, guess = cases[name]
    data = prob.data()
    t, variables, update, settings = resolve(prob, None, data)[:4]
    opts = traced_options(so.ILQROptions())
    us = tuple(jnp.asarray(u) for u in initial_controls(prob, guess))
    t0 = time.time(); st = jl(prob, variables, update, data, us, opts, settings); st.cost.block_until_ready(); tc = time.time() - t0
    sol = so.solve_spatiotemporal(prob, guess, progress=False)
    a, b = [], []
    for k in range(5):
        t0 = time.perf_counter(); st = jl(prob, variables, update, data, us, opts, settings); st.cost.block_until_ready(); a.append(time.perf_counter() - t0)
        t0 = time.perf_counter(); sol = so.solve_spatiotemporal(prob, guess, progress=False); b.append(time.perf_counter() - t0)
    print(f"{name:28s} compiled loop {np.median(a)*1e3:8.1f} ms  (J {float(st.cost):.6f}, outer {int(st.iteration)}, inner {int(st.inner_iterations)}, first call {tc:.1f}s) | python loop {np.median(b)*1e3:8.1f} ms (J {sol.cost:.6f}, outer {sol.info['outer_iterations']}, inner {sol.iterations}) ratio {np.median(b)/np.median(a):.2f}", flush=True)
