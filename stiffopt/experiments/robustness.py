r"""Robustness studies of the receding-horizon controller (:mod:`stiffopt.mpc`, issue 16).

Three controllers side by side on robots that differ from the planner's model:
open-loop commands, the time-indexed feedback law of Algorithm 1, and the event-triggered
receding-horizon controller (MPC), with and without its measured compute delay. This
module holds the whole study (its settings :data:`FULL`, :func:`run_robustness`, the
merging of parts); the studies themselves are in
:mod:`~stiffopt.experiments.robustness_brachiation` (multi-swing, single swing) and
:mod:`~stiffopt.experiments.robustness_hopping`.

* **Multi-swing** (Sect. 5): masses, inertias, friction, servo bandwidths and the spring
  constant scaled by independent ``U(1 - s, 1 + s)`` factors (as
  :func:`stiffopt.experiments.multiswing.robustness_study`), ``s`` = 0.5, 1, 2, 5 %; success:
  all three grasps within 1 cm. Open loop and feedback run in the batched rollouts
  (:func:`stiffopt.montecarlo.perturbed_rollouts`; feedback with state-triggered grasps, the
  hand closing at the closest approach within 1 cm, the same grasp model as the MPC runs,
  and with time-based grasps). The MPC cannot run inside the batched ``jit`` rollouts (each
  re-plan is a whole Algorithm 1 solve driven from Python), so its samples run one after
  another through the event-based simulator (:func:`stiffopt.simulate.simulate_events`,
  DOP853) with the same grasp guards. Grasp timing errors (every grasp moved by whole
  control steps within +-10 ms) are run for open loop and feedback only: the event-based
  simulator switches on guards, not on times.
  The multi-swing MPC (our choices, measured in docs/findings.md, session msmpc): the
  law's reference interpolated between the plan's nodes (sampled at 2 ms, a held reference
  fed back the plan's own motion and missed bar 2 by 95 mm at nominal parameters);
  re-plans at the grasps (20 iLQR iterations, 1 timing step) and, on the plan's own grid
  (``period_steps``: the remaining steps kept, not squeezed into the time left), every 30
  steps in the swing-up's last 1.2 s and every 10 steps within swings 2 and 3 (5
  iterations, 1 timing step; session 10's ``st5w2``, docs/findings.md: 13 of 24 samples
  against 10 for re-plans at set times before the grasps, the delayed MPC 5 against 1, at
  half the CPU time); in the MPC without the delay one early re-plan of the whole rest
  4 s before the planned grasp of bar 1 (``replan_before`` with a budget of its own: 100
  iterations, 4 timing steps; the rest of the swing-up on 10 ms steps, planned from the
  state predicted 1.5 s ahead; session 16: it removes the bar-1 misses, where a 4.6 s
  drift left the first re-plans 1.2 s before the grasp too little to correct); in the
  delayed MPC the same re-plan 5 s before the grasp, planned from the state 2.5 s ahead
  (the instant the undelayed one plans from), every re-plan limited to 0.7 of its lead
  (``lead_budget``: the early one stops at 1.75 s CPU with its best iterate, so it is
  ready when it takes over; session 17, robots 0-99: all bars on 82 / 80 / 69 of 100 at
  +-1 / 2 / 5 %, against 87 / 61 / 40-45 for the delayed MPC without it; without the limit,
  session 16, its CPU time exceeded its lead in 67 of 100 runs and it gained nothing); planning with the grasp position
  weight x100 (:func:`planning_params`: success is a grasp within 1 cm, while the paper's
  weight accepted a 9 mm miss for less effort from a re-timed grasp's state). The delayed
  MPC plans from the state predicted ``ms_lead`` ahead (its kept-grid re-plans 15 / 10 /
  10 steps ahead, ``period_lead_steps``) and waits for each re-plan's CPU time
  (``delay_clock="cpu"``: the 2-core CPU shared with other processes made wall times vary
  3-10x between identical re-plans). Both MPCs estimate the nine perturbed parameters from
  the measured motion before each re-plan (adaptive, ``ms_estimate``,
  :func:`multiswing_estimator`; session 13: with the nominal model the lead did no better
  than none, with the estimated one the delayed MPC caught all bars in 8 of 8 at +-1 %
  against 4 of 8 without the lead).
* **Hopping** (Sect. 6): :mod:`~stiffopt.experiments.robustness_hopping`; its delayed MPC
  waits for each re-plan's CPU time too (``hop_delay_clock``, the same reason). Each re-plan
  (two cycles ahead) runs 3 iLQR iterations per inner solve and one timing step
  (``hop_max_iter``, ``hop_max_outer``), starts its quasi-Newton matrix from the previous
  re-plan's (``hop_hessian_reuse``; the first re-plan of each phase computes the exact
  Hessian) and keeps its last inner iterate without a final re-solve
  (``hop_final_resolve``). Why (session 24, two processes side by side on the first half of
  the push map): 61.2 ms CPU per re-plan (median) against 82.2 ms with 5 iterations, the
  exact Hessian and the re-solve, the same 20 of 20 pushes recovered by both MPCs; over the
  whole study the undelayed MPC lost one push the slower budget recovered (+400 N late in
  the cycle; 39 of 40, the delayed MPC 40), and every controller hopped 1000 times without
  a fall on every terrain. The next cycle of the horizon is planned on 25 flight and 40
  stance steps (``hop_tail_steps``; the current cycle keeps 100 and 40). Why (session 25,
  side by side on the first half of the push map): 37.4 against 45.8 ms CPU per re-plan
  (median) with the full grid, the same 20 of 20 pushes recovered by both MPCs.
* **Single swing** (Sect. 4) with +-5 % mismatch, MPC re-planning at a fixed rate (every
  0.1 s, 5 iLQR iterations and one timing step with the exact Hessian and the final
  re-solve: ``swing_max_iter``, ``swing_hessian_reuse``, ``swing_final_resolve``). The
  hopper's cheaper budget does not carry over (session 25, side by side, the same 50
  robots): 3 iterations, the reused Hessian and no re-solve took 54 against 89 ms CPU per
  re-plan (median) but caught the bar on 34 against 52 % (MPC) and 36 against 60 %
  (delayed MPC).

Plans: the multi-swing plan is Algorithm 1 at dt = 10 ms (20 ms with ``quick``) from the
initialization chain of :mod:`~stiffopt.experiments.multiswing`, the temporal solve started
from each of its swing-up durations and chosen by its rule (the lowest J that converged,
:func:`multiswing_plan`), so computed in each run, not stored (a 5 ms plan takes most of an
hour on this CPU); every controller of a study runs the same plan. Re-plan timings exclude
the first compilation of each shortened problem (:meth:`MPCController.warmup`).
"""
from __future__ import annotations

import time

import numpy as np

from ..mpc import MPCOptions, replan_summary
from ..problems import brachiation as bx
from . import multiswing as ms
from .robustness_brachiation import (EVENT_CONTROLLERS, SPREADS, multiswing_plan,
                                     multiswing_study, planning_params, swing_plan,
                                     swing_study)
from .robustness_hopping import H, hopping_plan, hopping_study

# ---------------------------------------------------------------------- the whole study
FULL = {"ms_dt": 0.01, "ms_outer": ms.OUTER_CAP, "ms_samples": 200, "ms_mpc_samples": 200,
        "spreads": SPREADS, "ms_replan_period": None, "ms_max_iter": 20, "ms_grasp_weight": 100.0,
        "ms_replan_before": ((0, 4.0, 400, 100, 4),),
        "ms_replan_before_delayed": ((0, 5.0, 400, 100, 4),), "ms_lead": (2.5, 0.2, 0.2),
        "ms_lead_budget_delayed": 0.7,
        "ms_lead_undelayed": (1.5, 0.2, 0.2),
        "ms_period_steps": ((30, 1.2), 10, 10), "ms_period_budget": (5, 1),
        "ms_mpc_first": 0, "ms_controllers": EVENT_CONTROLLERS,
        "ms_min_remaining": 0.04, "ms_continuations": ms.CONTINUATIONS,
        "ms_delay_clock": "cpu", "ms_estimate": True,
        "ms_period_lead_steps_delayed": (15, 10, 10), "ms_lookahead_steps": None,
        "ms_period_budget_delayed": (5, 1), "ms_period_pipelined_delayed": False,
        "magnitudes": (-400.0, -300.0, -200.0, -100.0, 100.0, 200.0, 300.0, 400.0),
        "push_phases": (0.0, 0.25, 0.5, 0.75, 0.9), "hops": 1000,
        "hop_amplitudes": (0.02, 0.05), "hop_seeds": (0, 1, 2), "hop_max_iter": 3,
        "hop_max_outer": 1, "hop_cycles": 2, "hop_tail_steps": (25, 40), "hop_delay_clock": "cpu",
        "hop_temporal_method": "quasi-newton", "ms_temporal_method": "quasi-newton",
        "ms_hessian_reuse": 0, "hop_hessian_reuse": 1000, "hop_final_resolve": False,
        "swing_N": 200,
        "swing_samples": 200, "swing_mpc_samples": 50, "swing_max_iter": 5,
        "swing_hessian_reuse": 0, "swing_final_resolve": True, "swing_delay_clock": "wall"}
QUICK = {**FULL, "ms_dt": 0.02, "ms_outer": 4, "ms_samples": 8, "ms_mpc_samples": 3,
         # 4 timing steps never converge: 3 continuations of the capped chain (CI time)
         "ms_continuations": 3,
         "ms_replan_before": ((0, 4.0, 200, 100, 4),),        # 20 ms steps
         # the delayed MPC without its early re-plan (CI time), with its lead budget
         "ms_replan_before_delayed": (), "ms_lead": (0.6, 0.2, 0.2),
         "spreads": (0.01, 0.05), "magnitudes": (-300.0, 300.0),
         "push_phases": (0.0, 0.5), "hops": 10, "hop_seeds": (0,), "swing_N": 100, "swing_samples": 8,
         "swing_mpc_samples": 3}
STUDIES = ("multiswing", "hopping", "single_swing")


def multiswing_options(cfg=None):
    """The multi-swing study's MPC options ``(undelayed, delayed)`` from its settings
    (:data:`FULL` where ``cfg`` is None): re-plans at the grasps (``ms_max_iter``
    iterations, one timing step), at ``ms_replan_before`` (with its own budget) and, on
    the plan's own grid, every ``ms_period_steps`` (``ms_period_budget``), planned from
    the state predicted ``ms_lead_undelayed`` ahead; the delayed one at
    ``ms_replan_before_delayed``, from the state predicted ``ms_lead`` ahead (the
    kept-grid re-plans ``ms_period_lead_steps_delayed`` steps ahead, with
    ``ms_period_budget_delayed``, due every ``ms_period_steps`` of request time where
    ``ms_period_pipelined_delayed``), each re-plan limited to ``ms_lead_budget_delayed`` of
    its lead and waiting for its ``ms_delay_clock`` time."""
    cfg = FULL if cfg is None else cfg
    opts = MPCOptions(max_iter=cfg["ms_max_iter"], max_outer=1,
                      replan_period=cfg["ms_replan_period"], solver=ms.SOLVER_OPTIONS,
                      replan_before=tuple(cfg["ms_replan_before"]), reference="interpolate",
                      min_remaining=cfg["ms_min_remaining"],
                      period_steps=cfg["ms_period_steps"],
                      period_budget=cfg["ms_period_budget"],
                      temporal_method=cfg["ms_temporal_method"],
                      lead=cfg["ms_lead_undelayed"], hessian_reuse=cfg["ms_hessian_reuse"])
    delayed = opts._replace(replan_before=tuple(cfg["ms_replan_before_delayed"]),
                            lead=cfg["ms_lead"], delay_clock=cfg["ms_delay_clock"],
                            period_lead_steps=cfg["ms_period_lead_steps_delayed"],
                            lead_budget=cfg["ms_lead_budget_delayed"],
                            period_budget=cfg["ms_period_budget_delayed"],
                            period_pipelined=cfg["ms_period_pipelined_delayed"])
    return opts, delayed


def run_robustness(quick: bool = False, progress=None, studies=STUDIES, **settings) -> dict:
    """The studies (``quick``: coarse plans, a handful of samples, short runs); ``settings``
    override entries of :data:`FULL` / :data:`QUICK` (e.g. fewer samples)."""
    cfg = {**(QUICK if quick else FULL), **settings}
    unknown = set(settings) - set(FULL)
    if unknown:
        raise ValueError(f"settings: expected keys among {sorted(FULL)}, received "
                         f"{sorted(unknown)}")
    t0 = time.perf_counter()
    res, replans = {"settings": dict(cfg), "quick": quick}, []
    if "multiswing" in studies:
        opts, delayed = multiswing_options(cfg)
        mp, msol = multiswing_plan(cfg["ms_dt"], cfg["ms_outer"],
                                   continuations=cfg["ms_continuations"])
        if progress:
            progress(f"multiswing plan: from {msol.info['plan_start']}, T1, T2, Tf = "
                     f"{', '.join(f'{t:.3f}' for t in msol.switching_times)}, "
                     f"{msol.final_time:.3f} s, J {msol.cost:.3f} {msol.status.name} "
                     f"({msol.info.get('outer_iterations')} outer iterations)")
        res["multiswing"], r = multiswing_study(
            mp, msol, opts, samples=cfg["ms_samples"], mpc_samples=cfg["ms_mpc_samples"],
            spreads=tuple(cfg["spreads"]), progress=progress, opts_delayed=delayed,
            plan_params=planning_params(mp.params, cfg["ms_grasp_weight"]),
            estimate=cfg["ms_estimate"], mpc_first=cfg["ms_mpc_first"],
            controllers=tuple(cfg["ms_controllers"]),
            lookahead_steps=cfg["ms_lookahead_steps"])
        res["mpc_options_multiswing"] = _opts(opts)
        res["mpc_options_multiswing_delayed"] = _opts(delayed)
        replans += r
    if "hopping" in studies:
        # re-plans at touch-down and lift-off (docs/findings.md, session mpc3: re-planning
        # at lift-off only fell after 13 hops over +-5 cm ground where the time-indexed law
        # and the MPC re-planning at both events went on)
        opts = MPCOptions(max_iter=cfg["hop_max_iter"], max_outer=cfg["hop_max_outer"],
                          replan_at_events=True, solver=H.SOLVER_OPTIONS,
                          temporal_method=cfg["hop_temporal_method"],
                          hessian_reuse=cfg["hop_hessian_reuse"],
                          final_resolve=cfg["hop_final_resolve"])
        delayed = opts._replace(delay_clock=cfg["hop_delay_clock"])
        prob, hsol, gait = hopping_plan()
        res["hopping"], r = hopping_study(prob, hsol, gait, opts, np.asarray(cfg["magnitudes"]),
                                          np.asarray(cfg["push_phases"]), hops=cfg["hops"],
                                          amplitudes=tuple(cfg["hop_amplitudes"]),
                                          seeds=tuple(cfg["hop_seeds"]),
                                          cycles=cfg["hop_cycles"], progress=progress,
                                          opts_delayed=delayed,
                                          tail_steps=cfg["hop_tail_steps"])
        res["mpc_options_hopping"] = _opts(opts)
        res["mpc_options_hopping_delayed"] = _opts(delayed)
        replans += r
    if "single_swing" in studies:
        opts = MPCOptions(max_iter=cfg["swing_max_iter"], max_outer=1, replan_period=0.1,
                          solver=bx.SOLVER_OPTIONS, hessian_reuse=cfg["swing_hessian_reuse"],
                          final_resolve=cfg["swing_final_resolve"],
                          delay_clock=cfg["swing_delay_clock"])
        sp, ssol = swing_plan(cfg["swing_N"])
        res["single_swing"], r = swing_study(sp, ssol, opts, samples=cfg["swing_samples"],
                                             mpc_samples=cfg["swing_mpc_samples"],
                                             progress=progress)
        res["mpc_options_single_swing"] = _opts(opts)
        replans += r
    res["replan_ms"] = replan_summary(replans)
    res["wall_s"] = time.perf_counter() - t0
    res["_replans"] = replans
    return res


def merge(parts) -> dict:
    """Results of studies run separately (e.g. in parallel processes) as one: the overall
    re-plan summary from the pooled compute times (``_replans``)."""
    res = {}
    replans = []
    for p in parts:
        replans += p.get("_replans", [])
        res.update({k: v for k, v in p.items() if k not in ("_replans", "replan_ms", "wall_s")})
    res["replan_ms"] = replan_summary(replans)
    res["wall_s"] = max(p["wall_s"] for p in parts)
    res["_replans"] = replans
    return res


def keep(res, old, source) -> dict:
    """``res`` with the studies it lacks taken from ``old``, the ``results.json`` of an
    earlier study (``source``: where it came from), not re-run: their results, their MPC
    options and their re-plan summaries. ``kept_from`` records which studies came from
    where, with the earlier run's parts, settings and versions (and its own
    ``kept_from``, as ``earlier``). The pooled ``replan_ms``
    stays that of the studies run (an earlier study's compute times are summaries only)."""
    studies = [k for k in STUDIES if k not in res and k in old]
    if not studies:
        raise ValueError(f"keep: {source} holds none of the studies missing here "
                         f"(it has {sorted(k for k in STUDIES if k in old)}, these results "
                         f"{sorted(k for k in STUDIES if k in res)})")
    out = dict(res)
    for k in studies:
        out[k] = old[k]
        for o in (f"mpc_options_{k}", f"mpc_options_{k}_delayed"):
            if o in old:
                out[o] = old[o]
    out["kept_from"] = {"source": str(source), "studies": studies, "parts": old.get("parts"),
                        "settings": old.get("settings"), "versions": old.get("versions"),
                        "wall_s": old.get("wall_s"),
                        # where that run had kept some of them from in turn
                        "earlier": old.get("kept_from")}
    return out


def _opts(o: MPCOptions) -> dict:
    d = o._asdict()
    d["solver"] = {k: float(v) for k, v in o.solver._asdict().items()}
    return d
