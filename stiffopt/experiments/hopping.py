"""Hopping experiment of paper Sect. 6.3: one optimized cycle (complete and phase by phase),
then event-based running, a push and (full run) a push-recovery map.

The problem, its weights and the event-based running with its task errors (hops counted,
falls, gait resumed) are in :mod:`stiffopt.problems.hopping`; their names stay importable
from here. After a push, the run reports both "no fall" (``push_recovered``) and "the
periodic gait resumed" (``push_gait_resumed``).
"""
from __future__ import annotations

import numpy as np

from ..problems.hopping import *  # noqa: F401,F403
from ..problems.hopping import (GAIT_TOL, K_LEG, N_FLIGHT, N_STANCE, PAPER, Q_FOOT,  # noqa: F401
                                Q_MU, Q_TF, R, SOLVER_OPTIONS, THETA0, XD0, count_hops,
                                cycle_problem, effort, event_phases, f_flight, f_stance, fallen,
                                gait_resumed, liftoff_states, passive_cycle, passive_gait,
                                periodicity_cost, policy_of, run_cycles, touchdown,
                                touchdown_cost)

PUSHES = ((1.0, 0.05, 150.0), (2.0, 0.05, -250.0))


def _cost_terms(sol):
    return {"J": sol.cost, "T1": float(sol.durations[0]), "T_stance": float(sol.durations[1]),
            "T_f": sol.final_time, "status": sol.status.name, "terms": sol.cost_terms}


def robustness_map(sol, x0, magnitudes, phases, horizon=6.0, t_push=1.0):
    """Push recovery on a grid: push of ``fx`` [N] for 0.05 s at ``t_push + phase * T_f``.

    Returns ``ok[i, j]`` (bool) for magnitude i and phase j: still running at ``horizon``.
    """
    ok = np.zeros((len(magnitudes), len(phases)), dtype=bool)
    for i, fx in enumerate(magnitudes):
        for j, ph in enumerate(phases):
            t0 = t_push + ph * sol.final_time
            sim = run_cycles(policy_of(sol), x0, horizon, pushes=((t0, 0.05, fx),))
            ok[i, j] = not sim["failed"]
    return ok


def run_hopping(quick: bool = False, verbose: bool = False, progress=None) -> dict:
    """Sect. 6.3: optimize one cycle (complete and individual), then run event-based."""
    from ..sequential import solve_sequential
    from ..temporal import TemporalOptions, solve_spatiotemporal
    gait = passive_gait()
    prob = cycle_problem(gait)
    u0 = np.array([0.0, 0.0, gait["k_h"], gait["k_l"]])
    temporal = TemporalOptions(trust_radius=0.05, tol=1e-5)
    comp = solve_spatiotemporal(prob, u0, temporal=temporal, options=SOLVER_OPTIONS,
                                verbose=verbose)
    ind, parts = solve_sequential(prob, u0, optimize_durations=True, temporal=temporal,
                                  options=SOLVER_OPTIONS)
    # diagnostic: phase-by-phase at the complete-cycle durations (isolates the gains' role)
    ind_fixed, _ = solve_sequential(prob.replace(phases=[
        ph.__class__(ph.dynamics, ph.running_cost, ph.num_steps, float(d), ph.name)
        for ph, d in zip(prob.phases, comp.durations)]), u0, options=SOLVER_OPTIONS)
    horizon = 10.0 if quick else 60.0
    sims = {}
    for name, sol in (("complete", comp), ("individual", ind),
                      ("individual at complete durations", ind_fixed)):
        sims[name] = run_cycles(policy_of(sol), gait["x0"], horizon)
        if progress:
            progress(name)
    push = run_cycles(policy_of(comp), gait["x0"], 6.0, pushes=PUSHES)
    lo = liftoff_states(sims["complete"])
    x_periodic = lo[-1] if len(lo) else gait["x0"]
    passive = run_cycles(lambda j, t, x: u0, np.round(gait["x0"], 4), 200.0, control_dt=0.1)
    res = {"T1": float(comp.durations[0]), "T_f": comp.final_time, "J_complete": comp.cost,
           "J_individual": ind.cost, "T1_individual": float(ind.durations[0]),
           "T_stance_individual": float(ind.durations[1]),
           "cycles_complete": sims["complete"]["cycles"],
           "complete_failed": sims["complete"]["failed"],
           "cycles_individual": sims["individual"]["cycles"],
           "individual_failed": sims["individual"]["failed"],
           "J_individual_fixed_durations": ind_fixed.cost,
           "cycles_individual_fixed_durations": sims["individual at complete durations"]["cycles"],
           "individual_fixed_durations_failed":
               sims["individual at complete durations"]["failed"],
           "horizon_s": horizon, "push_recovered": not push["failed"],
           "push_gait_resumed": gait_resumed(push, x_periodic),
           "push_gait_tolerance": GAIT_TOL,
           "push_cycles": push["cycles"], "pushes": [list(p) for p in PUSHES],
           "passive": {"k_h": gait["k_h"], "k_l": gait["k_l"], "T1": gait["T1"],
                       "T_stance": gait["T_stance"], "residual": gait["residual"],
                       "x0": gait["x0"], "cycles_from_x0_rounded_4_decimals": passive["cycles"],
                       "fell": passive["failed"]},
           "complete": _cost_terms(comp), "individual": _cost_terms(ind),
           "weights": {"Q_Tf": Q_TF, "Q_foot": Q_FOOT, "Q_mu": Q_MU, "R": R},
           "N": [N_FLIGHT, N_STANCE], "paper": PAPER}
    if not quick:
        mags = np.array([-400.0, -300.0, -200.0, -100.0, 100.0, 200.0, 300.0, 400.0])
        phases = np.array([0.0, 0.25, 0.5, 0.75, 0.9])
        res["robustness"] = {"magnitudes_N": mags, "phases": phases,
                             "complete": robustness_map(comp, gait["x0"], mags, phases),
                             "individual": robustness_map(ind, gait["x0"], mags, phases)}
    return {"results": res, "complete": comp, "individual": ind, "problem": prob, "sims": sims,
            "push": push, "gait": gait}
