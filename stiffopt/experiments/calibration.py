r"""The paper's unstated weights recovered from its reported figures (issue 18).

Two fits with :func:`stiffopt.calibrate.calibrate`, each figure the result of a full solve:

* **Multi-swing** (Sect. 5.2, eq. 44). The paper states ``Q_T = Q_Tj``, ``R1``, ``R2`` and
  ``w_T``; the only unstated weight is that of the joint-limit penalty ``w_q`` (and its form:
  we keep ours, ``w_q max(0, |q2| - 1.745)^2`` in the swing-up). Free: ``w_q``. Targets: the
  fixed-time figures J sequential 101.053, J multi-phase 50.228, final errors 0.0697 and
  0.0020 m. Jacobian: J multi-phase by the envelope theorem (``dJ*/dw_q`` = the integrated
  penalty at the optimum), the others by finite differences of full solves (the
  sequential J is not the optimum of the cost it reports, so no envelope there). The
  figures jump between local optima of the inner solves when ``w_q`` changes by a few
  percent, so: a grid at dt = 10 ms and least squares from its best point, then at the
  paper's dt = 5 ms a grid (that weight and :data:`MS_GRID_FINE`) and least squares from its
  best point; the latter is the reported fit.
* **Hopping** (Sect. 6.2, eqs. 51-52). No weight is stated. Free: the periodicity weight
  ``w_per`` (``Q_Tf = w_per [0, 1, 1, 1, 1, .1, .1, .1, .1, 0]`` on ``x = [x, y, theta,
  phi, r, dx, dy, dtheta, dphi, dr]``: our pattern, its scale free), the touch-down
  weights ``Q_foot`` and ``Q_mu``, and ``R = diag(R1..R4)``. Targets: T1 0.410, Tf 0.487,
  J 1.624 (complete cycle) and T1_ind 0.410, stance_ind 0.080, J_ind 1.686 (phase by
  phase). Jacobian: J complete by the envelope theorem at the temporal optimum (durations
  and controls optimal), the other five by finite differences. Seven weights and six
  figures: at least one direction is undetermined (the singular values show which).

Residual scales (a choice; the paper prints 3-4 digits): durations 5 ms, costs 5 %,
errors 5 % (at least 0.5 mm).

Solve sizes: the fitting loops use dt = 10 ms (multi-swing) and N = (50, 20) steps
(hopping, then 4 more iterations at the experiment's N = (100, 40)) to keep each evaluation
cheap; the figures reported are those at dt = 5 ms and N = (100, 40). Every evaluation is
cached in ``OUT/*_cache.json``, the temporal re-run and the event-based runs in
``OUT/multiswing_temporal.json`` and ``OUT/hopping_runs.json`` (a rerun continues).

Event-based running: 30 s (about 60 hops; the paper's individual controller fell after 25).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..calibrate import Evaluation, calibrate, cost_parameter_gradient
from ..ilqr import ILQROptions
from ..problems import hopping as hop
from ..temporal import TemporalOptions
from . import multiswing as ms

MS_TARGETS = {"J_sequential": 101.053, "J_multiphase": 50.228,
              "final_error_sequential_m": 0.0697, "final_error_multiphase_m": 0.0020}
HOP_TARGETS = {"T1": 0.410, "T_f": 0.487, "J": 1.624, "T1_ind": 0.410, "T_stance_ind": 0.080,
               "J_ind": 1.686}
Q_TF_PATTERN = np.array([0.0, 1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1, 0.0])
HOP_OURS = {"w_per": 1000.0, "Q_foot": hop.Q_FOOT, "Q_mu": hop.Q_MU,
            **{f"R{i + 1}": float(v) for i, v in enumerate(hop.R)}}
HOP_BOUNDS = {"w_per": (10.0, 1e5), "Q_foot": (1e2, 1e6), "Q_mu": (0.1, 1e3),
              "R1": (1e-4, 1.0), "R2": (1e-4, 1.0), "R3": (1e-6, 0.1), "R4": (1e-10, 1e-5)}
HOP_TEMPORAL = TemporalOptions(trust_radius=0.05, tol=1e-5)
MS_OPTIONS = ILQROptions(mu_min=1e-3, mu_init=1e-2, max_iter=1500, mu_relative=False,
                         reg_alpha=0.0)
"""Multi-swing inner solves: the absolute regularization ``run_multiswing`` used when the fit
was computed (docs/findings.md), with a higher iteration cap (at 400, some sequential
swing-ups near the fitted ``w_q`` stopped at the cap); its chain solves at ``dt`` itself
(``solve_chain(coarse=None)``). Pinned so that the documented fit stays reproducible."""
MS_GRID = (30.0, 40.0, 50.0, 60.0, 75.0, 100.0)
MS_GRID_FINE = (150.0, 200.0, 300.0, 450.0, 600.0)
"""The grid at dt = 5 ms: the dt = 10 ms fit does not carry over to 5 ms (the figures jump
between local optima of the inner solves)."""


def _scale(name, value):
    if name.startswith("J"):
        return 0.05 * abs(value)
    if "error" in name:
        return max(0.05 * abs(value), 5e-4)
    return 5e-3


def targets_of(figures: dict) -> dict:
    return {k: (v, _scale(k, v)) for k, v in figures.items()}


# ------------------------------------------------------------------ multi-swing
def multiswing_figures(w_q, dt):
    """Fixed nominal times: sequential and multi-phase solves at joint-limit weight ``w_q``.

    Returns:
        ``(Evaluation, solutions)``; solutions = ``{"problem", "multi", "sequential",
        "u_init"}``.
    """
    from ..sequential import solve_sequential
    mp, u_init, multi = ms.solve_chain(dt, float(w_q), options=MS_OPTIONS, coarse=None)
    seq, _ = solve_sequential(mp, u_init, options=MS_OPTIONS)
    g = cost_parameter_gradient(mp, multi)
    figs = {"J_sequential": seq.cost, "J_multiphase": multi.cost,
            "final_error_sequential_m": ms.grasp_errors(seq, mp)[-1],
            "final_error_multiphase_m": ms.grasp_errors(multi, mp)[-1],
            "max_error_multiphase_m": max(ms.grasp_errors(multi, mp))}
    st = {"J_sequential": seq.status.name, "J_multiphase": multi.status.name,
          "final_error_sequential_m": seq.status.name,
          "final_error_multiphase_m": multi.status.name}
    ev = Evaluation(figs, {"J_multiphase": {"w_q": float(g["w_q"])}}, st)
    return ev, {"problem": mp, "multi": multi, "sequential": seq, "u_init": u_init}


def _ms_cache(out, dt):
    return Path(out) / f"multiswing_cache_dt{dt:g}_it{int(MS_OPTIONS.max_iter)}.json"


def fit_multiswing(out: Path, dt=0.01, max_nfev=4, grid=MS_GRID, verbose=False):
    """Fit of ``w_q`` to the four fixed-time figures (module doc): the figures jump between
    local optima as ``w_q`` changes, so a grid first, then least squares from its best.

    Returns:
        ``(CalibrationResult, grid rows)``; each row ``{"w_q", "figures", "statuses",
        "cost"}``.
    """
    from ..calibrate import evaluate_cached
    fam = lambda w: multiswing_figures(w["w_q"], dt)[0]  # noqa: E731
    tg = targets_of(MS_TARGETS)
    rows = []
    for w_q in grid:
        ev = evaluate_cached(fam, {"w_q": w_q}, _ms_cache(out, dt))
        r = np.array([(ev.figures[k] - v) / sc for k, (v, sc) in tg.items()])
        rows.append({"w_q": w_q, "figures": ev.figures, "statuses": ev.statuses,
                     "cost": float(0.5 * r @ r)})
        if verbose:
            print(f"grid w_q = {w_q:g}: cost {rows[-1]['cost']:.4g}", ev.figures, flush=True)
    best = min(rows, key=lambda r: r["cost"])["w_q"] if rows else 100.0
    fit = calibrate(fam, {"w_q": (10.0, 3000.0, best)}, tg, diff_step=0.05, max_nfev=max_nfev,
                    cache=_ms_cache(out, dt), verbose=verbose)
    return fit, rows


def multiswing_temporal(w_q, dt_fine=0.005, quick=False):
    """Temporal optimization at ``w_q``: at dt = 10 ms from the nominal times, then (unless
    ``quick``) coarse to fine at ``dt_fine`` from that optimum (as ``run_multiswing``)."""
    from ..temporal import solve_spatiotemporal
    mq, _, mq_multi = ms.solve_chain(0.01, float(w_q), options=MS_OPTIONS)
    coarse = solve_spatiotemporal(mq, [np.asarray(u) for u in mq_multi.u],
                                  temporal=ms.temporal_options(8),
                                  options=MS_OPTIONS)
    if quick:
        return coarse, mq
    mp = ms.multiswing_problem(dt_fine, float(w_q))
    fine = solve_spatiotemporal(mp, ms.refine_controls(coarse.u, mq, mp),
                                temporal=ms.temporal_options(15),
                                options=MS_OPTIONS, durations=coarse.durations)
    return fine, mp


# ------------------------------------------------------------------ hopping
def hopping_params(problem, w: dict) -> dict:
    """``problem.params`` with the weights ``w`` (names of :data:`HOP_OURS`)."""
    import jax.numpy as jnp
    return {**problem.params, "Q_Tf": jnp.asarray(w["w_per"] * Q_TF_PATTERN),
            "Q_foot": jnp.asarray(float(w["Q_foot"])), "Q_mu": jnp.asarray(float(w["Q_mu"])),
            "R": jnp.asarray([float(w[f"R{i}"]) for i in range(1, 5)])}


def hopping_figures(w: dict, N=(50, 20), gait=None):
    """Complete-cycle and phase-by-phase temporal optimizations at weights ``w``.

    Returns:
        ``(Evaluation, solutions)``; solutions = ``{"problem", "complete", "individual",
        "gait"}``.
    """
    from ..sequential import solve_sequential
    from ..temporal import solve_spatiotemporal
    gait = gait or hop.passive_gait()
    base = hop.cycle_problem(gait, N=N)
    prob = base.replace(params=hopping_params(base, w))
    u0 = np.array([0.0, 0.0, gait["k_h"], gait["k_l"]])
    comp = solve_spatiotemporal(prob, u0, temporal=HOP_TEMPORAL, options=hop.SOLVER_OPTIONS)
    ind, _ = solve_sequential(prob, u0, optimize_durations=True, temporal=HOP_TEMPORAL,
                              options=hop.SOLVER_OPTIONS)
    g = cost_parameter_gradient(prob, comp)
    dJ = {"w_per": float(np.asarray(g["Q_Tf"]) @ Q_TF_PATTERN),
          "Q_foot": float(g["Q_foot"]), "Q_mu": float(g["Q_mu"]),
          **{f"R{i + 1}": float(np.asarray(g["R"])[i]) for i in range(4)}}
    figs = {"T1": float(comp.durations[0]), "T_f": comp.final_time, "J": comp.cost,
            "T1_ind": float(ind.durations[0]), "T_stance_ind": float(ind.durations[1]),
            "J_ind": ind.cost}
    st = {k: (comp if k in ("T1", "T_f", "J") else ind).status.name for k in figs}
    return Evaluation(figs, {"J": dJ}, st), {"problem": prob, "complete": comp,
                                             "individual": ind, "gait": gait}


def fit_hopping(out: Path, N=(50, 20), max_nfev=30, verbose=False, start=None):
    """Least-squares fit of the seven weights of eqs. 51-52 to the six figures, from our
    weights or from ``start`` (e.g. a fit at fewer steps)."""
    gait = hop.passive_gait()
    start = HOP_OURS if start is None else start
    free = {k: (*HOP_BOUNDS[k], float(np.clip(start[k], *HOP_BOUNDS[k]))) for k in HOP_OURS}
    return calibrate(lambda w: hopping_figures(w, N, gait)[0], free, targets_of(HOP_TARGETS),
                     diff_step=0.1, max_nfev=max_nfev,
                     cache=Path(out) / f"hopping_cache_N{N[0]}-{N[1]}.json", verbose=verbose)


def hopping_cycles(sols, horizon):
    """Event-based running of the complete-cycle and the individual controllers."""
    out = {}
    for name in ("complete", "individual"):
        sim = hop.run_cycles(hop.policy_of(sols[name]), sols["gait"]["x0"], horizon)
        out[name] = {"cycles": sim["cycles"], "failed": bool(sim["failed"])}
    return out


# ------------------------------------------------------------------ the experiment
def _stored(path: Path, key: str, compute):
    """``compute()`` (a JSON-ready dict) through ``path``, a JSON file of results by key, so
    that a rerun of the experiment continues where the last one stopped."""
    import json
    store = json.loads(path.read_text()) if path.exists() else {}
    if key not in store:
        from ..io import write_json
        store[key] = compute()
        write_json(path, store)
        store = json.loads(path.read_text())
    return store[key]


def _temporal_summary(w_q, quick):
    sol, prob = multiswing_temporal(w_q, quick=quick)
    return {"T_switch": sol.switching_times.tolist(), "T_f": sol.final_time, "J": sol.cost,
            "status": sol.status.name, "inner_status": sol.info.get("inner_status"),
            "outer_iterations": sol.info.get("outer_iterations"),
            "grasp_errors_m": ms.grasp_errors(sol, prob)}


def _hopping_row(w, N, horizon):
    ev, sols = hopping_figures(w, N)
    cyc = hopping_cycles(sols, horizon)
    return {**ev.figures, "statuses": ev.statuses,
            "cycles_complete": cyc["complete"]["cycles"],
            "complete_failed": cyc["complete"]["failed"],
            "cycles_individual": cyc["individual"]["cycles"],
            "individual_failed": cyc["individual"]["failed"]}


def _ms_confirm(out: Path, w_q, dt):
    """Fixed-time figures at ``w_q`` and ``dt`` through the disk cache."""
    from ..calibrate import evaluate_cached
    return evaluate_cached(lambda w: multiswing_figures(w["w_q"], dt)[0], {"w_q": w_q},
                           _ms_cache(out, dt))


def run_calibration(out, quick: bool = False, verbose: bool = False) -> dict:
    """Both fits, then every figure re-computed at the fitted weights (module doc).

    ``quick``: fewer least-squares iterations, no confirmation at dt = 5 ms / N = (100, 40)
    (the fitting sizes are reported), 10 s of event-based running instead of 30 s (about 60
    hops; the paper's individual controller fell after 25).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # multi-swing
    msf, grid = fit_multiswing(out, dt=0.01, max_nfev=2 if quick else 4,
                               grid=(50.0,) if quick else MS_GRID, verbose=verbose)
    dt = 0.01 if quick else 0.005
    fine, msf5 = [], None
    if not quick:   # at the paper's dt: grid (with the dt = 10 ms fit), least squares from its best
        msf5, fine = fit_multiswing(out, dt=dt, max_nfev=3,
                                    grid=(msf.weights["w_q"],) + MS_GRID_FINE, verbose=verbose)
    w_q = (msf5 or msf).weights["w_q"]
    fitted, ours = _ms_confirm(out, w_q, dt), _ms_confirm(out, ms.W_Q, dt)
    temp = _stored(out / "multiswing_temporal.json", f"w_q={w_q:.8g} quick={quick}",
                   lambda: _temporal_summary(w_q, quick))
    msr = {"weights": {"w_q": w_q}, "weights_ours": {"w_q": ms.W_Q},
           **{k: fitted.figures[k] for k in MS_TARGETS},
           "max_error_multiphase_m": fitted.figures["max_error_multiphase_m"],
           "statuses": fitted.statuses,
           "T_switch": temp["T_switch"], "T_f": temp["T_f"], "J_temporal": temp["J"],
           "temporal_status": temp["status"], "temporal_inner_status": temp["inner_status"],
           "temporal_outer_iterations": temp["outer_iterations"],
           "temporal_grasp_errors_m": temp["grasp_errors_m"],
           "ours": {**ours.figures, "statuses": ours.statuses}, "dt_fit": dt,
           "dt_reported": dt, "fit": (msf5 or msf).summary(), "fit_dt_0.01": msf.summary(),
           "grid_dt_0.01": grid, "grid_dt_reported": fine,
           "w_q_fit_dt_0.01": msf.weights["w_q"], "paper": ms.PAPER}
    # hopping
    hf = fit_hopping(out, N=(50, 20), max_nfev=2 if quick else 30, verbose=verbose)
    N = (50, 20) if quick else (hop.N_FLIGHT, hop.N_STANCE)
    coarse_fit = None
    if not quick:   # coarse to fine: a few more iterations at the experiment's step counts
        coarse_fit = hf
        hf = fit_hopping(out, N=N, max_nfev=4, verbose=verbose, start=coarse_fit.weights)
    horizon = 10.0 if quick else 30.0
    hr = {"weights": hf.weights, "weights_ours": HOP_OURS, "N_fit": list(N), "N": list(N),
          "horizon_s": horizon, "fit": hf.summary(), "paper": hop.PAPER,
          "fit_N50-20": None if coarse_fit is None else coarse_fit.summary()}
    for name, w in (("fitted", hf.weights), ("ours", HOP_OURS)):
        key = " ".join(f"{k}={w[k]:.8g}" for k in HOP_OURS) + f" N={N} horizon={horizon}"
        row = _stored(out / "hopping_runs.json", key, lambda w=w: _hopping_row(w, N, horizon))
        if name == "fitted":
            hr.update(row)
        else:
            hr["ours"] = row
    return {"hopping": hr, "multiswing": msr, "quick": quick}
