"""Experiments of paper Sect. 4: temporal optimization of one swing, variable vs fixed
stiffness, and the reachable range. Each ``run_*`` returns plain data (dicts of numbers
and :class:`~stiffopt.Solution` objects); plotting and writing live elsewhere.
"""
from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from ..hybrid import batch_data
from ..simulate import replay
from ..solver import solve_batch
from ..status import Status, batch_status
from ..temporal import TemporalOptions, solve_spatiotemporal, solve_spatiotemporal_batch
from ..problems import brachiation as bx

PAPER = {"T_opt": 0.806, "J_opt": 2.979, "J_fixed": 9.528, "J_variable": 2.979,
         "range_variable": [0.39, 0.59], "range_fixed": [0.42, 0.52]}
TEMPORAL = TemporalOptions(trust_radius=0.05, tol=1e-5)
FIXED_T = [0.70, 0.75, 0.80, 0.85, 0.90]


def _settings(quick):
    return {"N": 100 if quick else bx.N_STEPS, "integrator": bx.INTEGRATOR,
            "dense_T": np.round(np.arange(0.70, 0.9001, 0.05 if quick else 0.01), 3)}


def replay_errors(problem, sol):
    """Final gripper error of the open-loop and feedback replays, and the replayed cost."""
    ol = replay(problem, sol, feedback=False)
    fb = replay(problem, sol, feedback=True)
    return {"replay_error_m": bx.gripper_error(ol.x[-1][-1], problem),
            "replay_feedback_error_m": bx.gripper_error(fb.x[-1][-1], problem),
            "replay_cost": ol.cost, "replay_feedback_cost": fb.cost}, ol


def fixed_horizon_sweep(problem, Ts, u_init):
    """Fixed-T solves for every T in ``Ts``, batched with ``vmap``."""
    B = len(Ts)
    data = batch_data(problem.data(), B, durations=jnp.asarray(Ts)[:, None])
    us = tuple(jnp.tile(jnp.asarray(u)[None], (B, 1, 1)) for u in u_init)
    st = solve_batch(problem, data, us, options=bx.SOLVER_OPTIONS)
    xs_end = np.asarray(st.xs[-1][:, -1])
    return [{"T": float(T), "J": float(st.cost[i]),
             "final_error_m": bx.gripper_error(xs_end[i], problem),
             "status": Status(int(st.status[i])).name, "iterations": int(st.iteration[i])}
            for i, T in enumerate(Ts)], st


def run_swing(quick: bool = False, verbose: bool = False) -> dict:
    """Sect. 4.3: optimal T for d_start = 0.42 m, d_target = 0.46 m, and fixed horizons."""
    s = _settings(quick)
    prob = bx.swing_problem(N=s["N"], integrator=s["integrator"])
    t0 = time.perf_counter()
    sol = solve_spatiotemporal(prob, np.zeros(2), temporal=TEMPORAL, options=bx.SOLVER_OPTIONS,
                               verbose=verbose)
    t_opt = time.perf_counter() - t0
    rep, ol = replay_errors(prob, sol)
    t1 = time.perf_counter()
    dense, st = fixed_horizon_sweep(prob, s["dense_T"], sol.u)
    t_sweep = time.perf_counter() - t1
    fixed = [d for d in dense if any(abs(d["T"] - T) < 1e-9 for T in FIXED_T)]
    res = {"T_f": sol.final_time, "J": sol.cost,
           "final_error_m": bx.gripper_error(sol.x[-1][-1], prob), **rep,
           "status": sol.status.name, "outer_iterations": sol.info["outer_iterations"],
           "inner_iterations": sol.iterations, "cost_terms": sol.cost_terms,
           "fixed_T": fixed, "dense_T": dense,
           # nanargmin: a failed point's NaN J is never the minimum (argmin would pick it)
           "dense_T_argmin": float(dense[int(np.nanargmin([d["J"] for d in dense]))]["T"]),
           "time_temporal_s": t_opt, "time_sweep_s": t_sweep,
           "settings": {"N": s["N"], "integrator": s["integrator"], "d_start": bx.D_START,
                        "d_target": bx.D_TARGET, "T_nominal": bx.T_NOMINAL,
                        "QT": list(bx.QT), "R1": list(bx.R1), "R2": bx.R2},
           "paper": {"T_f": PAPER["T_opt"], "J": PAPER["J_opt"]}}
    fixed_traj = [{"T": float(T), "x": np.asarray(st.xs[0][i]), "u": np.asarray(st.us[0][i])}
                  for i, T in enumerate(s["dense_T"]) if any(abs(T - F) < 1e-9 for F in FIXED_T)]
    return {"results": res, "solution": sol, "problem": prob, "fixed": fixed_traj,
            "replay": ol}


def run_stiffness(quick: bool = False, verbose: bool = False) -> dict:
    """Sect. 4.4: optimal variable stiffness against optimal fixed (constant u2) stiffness."""
    s = _settings(quick)
    var = bx.swing_problem(N=s["N"], integrator=s["integrator"])
    sv = solve_spatiotemporal(var, np.zeros(2), temporal=TEMPORAL, options=bx.SOLVER_OPTIONS,
                              verbose=verbose)
    fix = bx.swing_problem(N=s["N"], integrator=s["integrator"], fixed_stiffness=True, u2=0.3)
    tf = TemporalOptions(trust_radius=0.05, tol=1e-5, free_params=("u2",),
                         param_bounds={"u2": (0.0, np.pi / 2)})
    sf = solve_spatiotemporal(fix, np.zeros(1), temporal=tf, options=bx.SOLVER_OPTIONS,
                              verbose=verbose)
    res = {"J_variable": sv.cost, "J_fixed": sf.cost, "u2_fixed": float(sf.params["u2"]),
           "T_variable": sv.final_time, "T_fixed": sf.final_time,
           "final_error_variable_m": bx.gripper_error(sv.x[-1][-1], var),
           "final_error_fixed_m": bx.gripper_error(sf.x[-1][-1], fix),
           "status_variable": sv.status.name, "status_fixed": sf.status.name,
           "paper": {"J_variable": PAPER["J_variable"], "J_fixed": PAPER["J_fixed"]}}
    return {"results": res, "variable": sv, "fixed": sf, "problem_variable": var,
            "problem_fixed": fix}


def run_range(quick: bool = False, tolerance: float = 0.01) -> dict:
    """Sect. 4.4: reachable targets from d_start = 0.42 m, T optimized for each (batched)."""
    s = _settings(quick)
    targets = np.round(np.arange(0.35, 0.6501, 0.01), 3)  # quick: N = 100, same targets
    from tqdm.auto import tqdm

    from ..driver import bars_enabled
    out = {"targets": []}
    errs = {}
    kinds = tqdm(("variable", "fixed"), desc=f"range sweep ({len(targets)} targets batched)",
                 unit="kind", disable=not bars_enabled())
    for kind in kinds:
        fixed = kind == "fixed"
        prob = bx.swing_problem(N=s["N"], integrator=s["integrator"], fixed_stiffness=fixed)
        base = prob.data()
        B = len(targets)
        data = batch_data(base, B)
        data.params["target"] = jnp.stack([jnp.array([d, 0.0, 0.0, 0.0]) for d in targets])
        us = (jnp.zeros((B, s["N"], prob.control_dim)),)
        temporal = TEMPORAL if not fixed else TemporalOptions(
            trust_radius=0.05, tol=1e-5, free_params=("u2",), param_bounds={"u2": (0.0, np.pi / 2)})
        t0 = time.perf_counter()
        st, durs = solve_spatiotemporal_batch(prob, data, us, temporal=temporal,
                                              options=bx.SOLVER_OPTIONS)
        elapsed = time.perf_counter() - t0
        xe = np.asarray(st.inner.xs[-1][:, -1])
        e = [bx.gripper_error(xe[i], prob, jnp.array([targets[i], 0.0])) for i in range(B)]
        # each solve's status (the outer one, or the inner one where the outer loop
        # converged on an unconverged inner solve): a target within the tolerance whose
        # solve did not converge is reached by a motion not shown optimal
        status = [batch_status(int(st.status[i]), int(st.inner.status[i])).name
                  for i in range(B)]
        errs[kind] = (e, np.asarray(st.cost), durs[:, 0], elapsed, status)
        ok = [d for d, ei in zip(targets, e) if ei <= tolerance]
        out[kind] = [float(min(ok)), float(max(ok))] if ok else None
        out[f"not_converged_{kind}"] = [float(d) for d, si in zip(targets, status)
                                        if si != Status.CONVERGED.name]
        out[f"time_{kind}_s"] = elapsed
    for i, d in enumerate(targets):
        out["targets"].append({"d_target": float(d),
                               "variable_error_m": errs["variable"][0][i],
                               "fixed_error_m": errs["fixed"][0][i],
                               "variable_J": float(errs["variable"][1][i]),
                               "fixed_J": float(errs["fixed"][1][i]),
                               "variable_T": float(errs["variable"][2][i]),
                               "fixed_T": float(errs["fixed"][2][i]),
                               "variable_status": errs["variable"][4][i],
                               "fixed_status": errs["fixed"][4][i]})
    out["tolerance_m"] = tolerance
    out["settings"] = {"N": s["N"], "integrator": s["integrator"], "quick": quick}
    out["paper"] = {"variable": PAPER["range_variable"], "fixed": PAPER["range_fixed"]}
    return {"results": out}
