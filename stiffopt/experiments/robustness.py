r"""Robustness studies of the receding-horizon controller (:mod:`stiffopt.mpc`, issue 16).

Three controllers side by side on robots that differ from the planner's model:
open-loop commands, the time-indexed feedback law of Algorithm 1, and the event-triggered
receding-horizon controller (MPC), with and without its measured compute delay.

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
  a fall on every terrain.
* **Single swing** (Sect. 4) with +-5 % mismatch, MPC re-planning at a fixed rate.

Plans: the multi-swing plan is Algorithm 1 at dt = 10 ms (20 ms with ``quick``) from the
initialization chain of :mod:`~stiffopt.experiments.multiswing`, the temporal solve started
from each of its swing-up durations and chosen by its rule (the lowest J that converged,
:func:`multiswing_plan`), so computed in each run, not stored (a 5 ms plan takes most of an
hour on this CPU); every controller of a study runs the same plan. Re-plan timings exclude
the first compilation of each shortened problem (:meth:`MPCController.warmup`).
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..estimation import ParameterEstimator
from ..models import brachiator as br
from ..mpc import MPCController, MPCOptions, replan_summary
from ..problems import brachiation as bx
from ..simulate import EventPhase, simulate_events
from . import multiswing as ms

SPREADS = (0.005, 0.01, 0.02, 0.05)
#: control period of the event-based brachiation runs [s] (every controller): a re-planned
#: phase keeps its step count on a shorter horizon, so its grid is finer than the first
#: plan's; sampled at the first plan's rate its saturated (bang-bang) commands alias
#: (single swing N = 100, +-5 %, the same 8 samples: MPC grasped 4 at the plan's 8 ms, 5 at
#: 2 ms, 6 at 1 ms; the feedback law 6 at all three: weak evidence, few samples; docs/
#: findings.md). 2 ms is a servo-loop rate a robot keeps.
CONTROL_DT = 2e-3
TOL = ms.GRASP_RADIUS


# ---------------------------------------------------------------------- plans
def multiswing_plan(dt, max_outer, fine_outer=5, starts=ms.TEMPORAL_STARTS):
    """Algorithm 1 on the multi-swing at step ``dt``, chosen as ``reproduce multiswing``
    chooses its result: from the initialization chain at dt = 10 ms, one temporal solve
    (``max_outer`` timing steps) from each swing-up duration in ``starts`` (and the nominal
    one), the lowest-J one continued while it ends at its cap
    (:func:`~stiffopt.experiments.multiswing.continue_capped`), and of these the lowest J
    that ended ``CONVERGED``, else the lowest J
    (:func:`~stiffopt.experiments.multiswing.pick_result`). For ``dt`` < 10 ms that optimum,
    its controls held over the finer steps
    (:func:`~stiffopt.experiments.multiswing.refine_controls`), starts ``fine_outer`` timing
    steps at ``dt`` (coarse to fine). ``sol.info["plan_start"]`` names the start chosen,
    ``sol.info["plan_starts"]`` has each start's T1, Tf, J and status."""
    from ..temporal import solve_spatiotemporal
    coarse = max(dt, 0.01)
    mp, _, multi = ms.solve_chain(coarse)
    sols = ms.timing_candidates(mp, multi, starts, max_outer)
    start = ms.pick_result(sols)
    sol = sols[start]
    if dt < coarse - 1e-12:
        fine = ms.multiswing_problem(dt, ms.W_Q)
        sol = solve_spatiotemporal(fine, ms.refine_controls(sol.u, mp, fine),
                                   durations=sol.durations, options=ms.SOLVER_OPTIONS,
                                   temporal=ms.temporal_options(fine_outer))
        mp = fine
    sol.info["plan_start"] = start
    sol.info["plan_starts"] = {n: {"T_switch": s.switching_times.tolist(), "T_f": s.final_time,
                                   "J": s.cost, "status": s.status.name,
                                   "outer_iterations": s.info.get("outer_iterations")}
                               for n, s in sols.items()}
    return mp, sol


def swing_plan(N):
    from ..temporal import solve_spatiotemporal
    from .swing import TEMPORAL
    prob = bx.swing_problem(N=N)
    return prob, solve_spatiotemporal(prob, np.zeros(2), temporal=TEMPORAL,
                                      options=bx.SOLVER_OPTIONS)


def _law_only(prob, sol, reference="hold"):
    """The plan's time-indexed law through the controller (no re-plans): the feedback
    baseline in the same event-based simulator, on the same samples, as the MPC (and with
    its ``reference`` between the plan's nodes)."""
    return MPCController(prob, sol, MPCOptions(replan_at_events=False, reference=reference))


from .robustness_hopping import (CELL, HOP_WRAP, H, _controller, hop_run,  # noqa: E402
                                 hopping_plan, hopping_study, liftoff_cost)


# ---------------------------------------------------------------------- multi-swing
def _mismatched(p, s, samples, seed):
    from ..montecarlo import sample_parameters
    pb, _ = sample_parameters({"robot": p["robot"], "act": p["act"]},
                              {k: s for k in ms.ROBUST_SPREAD}, samples, seed)
    nominal = jax.tree_util.tree_map(
        lambda a: jnp.broadcast_to(jnp.asarray(a, float), (samples,) + jnp.shape(a)), p)
    return {**nominal, "robot": pb["robot"], "act": pb["act"],
            "robot_flipped": br.flipped(pb["robot"])}


def _pick(batch, i):
    return jax.tree_util.tree_map(lambda a: a[i], batch)


def _grasp_errors(ends, params, p):
    out = []
    for j in range(3):
        y = jax.vmap(br.gripper)(jnp.asarray(ends[:, j]), params[ms.ROBOT_OF_PHASE[j]])
        out.append(np.hypot(np.asarray(y[:, 0]) - float(p["d"][j]), np.asarray(y[:, 1])))
    return np.stack(out, axis=1)


def _batched_rates(mp, sol, params_b, shifts=None):
    """Success of open loop, feedback (time-based) and feedback (state-triggered)."""
    from ..montecarlo import perturbed_rollouts, success_rate
    out = {}
    extra = int(0.2 * min(mp.num_steps))
    for name, fb, guards in (("open_loop", False, None), ("feedback_time_based", True, None),
                             ("feedback", True, None if shifts is not None else
                              ms.grasp_guards(TOL, "closest"))):
        ends, _, fired = perturbed_rollouts(mp, sol, params_b, feedback=fb, shifts=shifts,
                                            guards=guards, max_extra=extra, return_events=True)
        e = _grasp_errors(ends, params_b, mp.params)
        if guards is not None:
            e = np.where(fired, np.minimum(e, TOL), np.maximum(e, np.nextafter(TOL, 1)))
        out[name] = success_rate(e, TOL)
    return out


def multiswing_event_run(mp, sol, policy, params):
    """One state-triggered multi-swing run (grasp at the closest approach within 1 cm).

    Returns:
        ``{"success", "grasped" (bars grasped, 0-3), "errors_m", "t"}``: per bar reached, the
        gripper's distance from it at the grasp, or, at the first bar missed, its closest
        approach in that phase (sampled at the control rate) and when; success when all
        three grasps happen.
    """
    guards = ms.grasp_guards(TOL, "closest")
    phases = [EventPhase(mp.phases[j].dynamics, guards[j], 1.0, ms.handhold if j < 2 else None)
              for j in range(3)]
    dts = np.minimum(sol.durations / np.asarray(mp.num_steps), CONTROL_DT)
    sim = simulate_events(phases, np.asarray(mp.x0, float), policy, params,
                          t_end=1.3 * sol.final_time, max_events=3, control_dt=tuple(dts),
                          arm_after=tuple(0.5 * sol.durations))
    n = len(sim["events"])
    errors, times = [], []
    for j in range(min(n + 1, 3)):
        xs = sim["event_states"][j:j + 1] if j < n else sim["x"][sim["phase"] == j]
        ts = [sim["events"][j][0]] if j < n else sim["t"][sim["phase"] == j]
        y = np.asarray(jax.vmap(br.gripper, (0, None))(jnp.asarray(xs),
                                                       params[ms.ROBOT_OF_PHASE[j]]))
        e = np.hypot(y[:, 0] - float(params["d"][j]), y[:, 1])
        i = int(np.argmin(e))
        errors.append(float(e[i]))
        times.append(float(ts[i]))
    return {"success": bool(n == 3 and not sim["failed"]), "grasped": n,
            "errors_m": errors, "t": times}


def _with_flipped(p):
    """The parameters with the mirrored robot of swing 2 recomputed from ``robot``."""
    return {**p, "robot_flipped": br.flipped(p["robot"])}


def multiswing_estimator(mp, window=300, iterations=1):
    """The adaptive MPC's estimator of the nine parameters the study perturbs
    (:data:`~stiffopt.experiments.multiswing.ROBUST_SPREAD`) from the measured motion
    (:class:`~stiffopt.estimation.ParameterEstimator`; the mirrored robot of swing 2 derived
    from the estimate)."""
    return ParameterEstimator(mp, ms.ROBUST_SPREAD, window=window, iterations=iterations,
                              derive=_with_flipped)


def planning_params(p, grasp_weight):
    """The multi-swing's parameters with the grasp weights on the gripper's position
    (``Q[:2]``, eq. 44's via-point and terminal costs) scaled by ``grasp_weight``: what the
    MPC plans with (module doc)."""
    Q = jnp.asarray(p["Q"])
    return {**p, "Q": Q.at[:2].multiply(grasp_weight)}


def _event_runs(mp, sol, c, pb, n, label, replans, progress, first=0):
    runs = []
    for b in range(first, first + n):
        c.reset()
        n0 = len(c.replans)
        r = multiswing_event_run(mp, sol, c.policy, _pick(pb, b))
        runs.append({"success": r["success"], "grasped": r["grasped"],
                     "errors_mm": [round(1e3 * e, 3) for e in r["errors_m"]]})
        replans += c.replans[n0:]
        if progress:
            progress(f"multiswing {label} {b + 1}/{first + n}: {sum(x['success'] for x in runs)} "
                     f"succeeded; this one {r['grasped']} grasps, errors "
                     f"{runs[-1]['errors_mm']} mm")
    return runs


#: the multi-swing study's event-based controllers: the time-indexed law, the MPC, the MPC
#: waiting for its compute
EVENT_CONTROLLERS = ("feedback_event", "mpc", "mpc_delayed")
#: per event-based controller: None (the law alone) or whether the MPC waits for its compute
_DELAYED = {"feedback_event": None, "mpc": False, "mpc_delayed": True}


def multiswing_study(mp, sol, opts, samples, spreads=SPREADS, seed=0, mpc_samples=None,
                     timing_ms=10.0, progress=None, opts_delayed=None, plan_params=None,
                     estimate=False, mpc_first=0, controllers=EVENT_CONTROLLERS):
    """Success rates against the parameter spread; ``mpc_samples`` (default ``samples``)
    of each spread run event-based under the time-indexed law, the MPC (``opts``) and the
    MPC with the compute delay (``opts_delayed``, default ``opts``), the MPCs planning
    with ``plan_params`` (default the nominal ones; with ``estimate``, adaptive: with
    those parameters' estimates from the measured motion, :func:`multiswing_estimator`).
    The samples of spread ``s`` use seed
    ``seed + round(1000 s)`` whatever the other spreads (parts of a study run separately
    draw the same robots). Also one event-based run per controller at the nominal
    parameters (``nominal``: grasps and per-bar errors). ``mpc_first``: the index of the
    first robot of the event-based runs among the ``samples`` drawn (robots ``mpc_first``
    ... ``mpc_first + mpc_samples - 1``), so that parts of one level run side by side;
    ``benchmarks/robustness_parts.py`` joins them. ``controllers``: which of
    :data:`EVENT_CONTROLLERS` run event-based (the others are left out of the result)."""
    mpc_samples = samples - mpc_first if mpc_samples is None else mpc_samples
    if mpc_first < 0 or mpc_first + mpc_samples > samples:
        raise ValueError(f"multiswing_study: event-based robots {mpc_first} ... "
                         f"{mpc_first + mpc_samples - 1}, expected within the {samples} "
                         "drawn")
    unknown = set(controllers) - set(EVENT_CONTROLLERS)
    if unknown or not controllers:
        raise ValueError(f"multiswing_study: controllers {tuple(controllers)}, expected some "
                         f"of {EVENT_CONTROLLERS}")
    keys = tuple((_DELAYED[k], k) for k in EVENT_CONTROLLERS if k in controllers)
    rows = {k: [] for k in ("open_loop", "feedback", "feedback_time_based") + tuple(
        key for _, key in keys)}
    runs = {k: [] for _, k in keys}
    replans, nominal = [], {}
    robots = {s: _mismatched(mp.params, s, samples, seed + int(round(1000 * s)))
              for s in spreads}
    for s in spreads:
        for k, v in _batched_rates(mp, sol, robots[s]).items():
            rows[k].append(v)
    nominal_b = _mismatched(mp.params, 0.0, 1, seed)
    # one controller at a time, the compiled programs of the one before freed: each step
    # count of a controller's re-plans is a program of its own, and with the plan's, the
    # batched rollouts' and two controllers' in one process LLVM ran out of memory (its
    # mappings; session 12, the kept-grid re-plans of period_steps)
    for d, key in keys:
        jax.clear_caches()
        c = _law_only(mp, sol, opts.reference) if d is None else _controller(
            mp, sol, opts if (opts_delayed is None or not d) else opts_delayed, d,
            params=plan_params, estimator=multiswing_estimator(mp) if estimate else None)
        nominal[key] = _event_runs(mp, sol, c, nominal_b, 1, f"nominal {key}", replans,
                                   progress)[0]
        for s in spreads:
            r = _event_runs(mp, sol, c, robots[s], mpc_samples, f"+-{100 * s:g} % {key}",
                            replans, progress, mpc_first)
            runs[key].append(r)
            rows[key].append(float(np.mean([x["success"] for x in r])))
        del c
    dt = float(np.min(sol.durations / np.asarray(mp.num_steps)))
    k = int(round(timing_ms * 1e-3 / dt))
    shifts = np.random.default_rng(seed + 100).integers(-k, k + 1, size=(samples, 3))
    timing = _batched_rates(mp, sol, _mismatched(mp.params, 0.0, samples, seed), shifts)
    return {"mismatch": list(spreads), **rows, "samples": samples, "mpc_samples": mpc_samples,
            "mpc_first": mpc_first,
            "adaptive": bool(estimate),
            "event_runs": runs, "nominal": nominal,
            "timing_errors": {"ms": timing_ms, "open_loop": timing["open_loop"],
                              "feedback": timing["feedback_time_based"], "mpc": None},
            "replan_ms": replan_summary(replans), "plan": {
                "T_switch": sol.switching_times.tolist(), "T_f": sol.final_time, "J": sol.cost,
                "status": sol.status.name, "outer_iterations": sol.info.get("outer_iterations"),
                "start": sol.info.get("plan_start"), "starts": sol.info.get("plan_starts"),
                "dt": dt, "grasp_errors_m": ms.grasp_errors(sol, mp)}}, replans


# ---------------------------------------------------------------------- single swing
def _swing_guard(x, p):
    y = br.gripper(x, p["robot"])
    e = y[:2] - p["target"][:2]
    return jnp.where(e @ e < TOL ** 2, e @ y[2:], -1.0)


def swing_run(prob, sol, ctrl, params, disturbance=None):
    """One single swing under ``ctrl`` (an :class:`MPCController`, reset here) on the robot
    ``params``; the hand closes at the closest approach within 1 cm of the bar, no earlier
    than half the planned swing. Returns ``{"grasped", "t_grasp", "planned_T"}``."""
    from ..hybrid import initial_state
    ctrl.reset()
    ph = [EventPhase(prob.phases[0].dynamics, _swing_guard, 1.0, None)]
    x0 = np.asarray(initial_state(prob, prob.data()), float)
    sim = simulate_events(ph, x0, ctrl.policy, params, t_end=1.3 * sol.final_time,
                          max_events=1,
                          control_dt=min(float(sol.durations[0] / prob.num_steps[0]), CONTROL_DT),
                          arm_after=0.5 * sol.final_time, disturbance=disturbance)
    ok = len(sim["events"]) == 1
    return {"grasped": ok, "t_grasp": sim["events"][0][0] if ok else None,
            "planned_T": sol.final_time}


def swing_study(prob, sol, opts, samples, mpc_samples, spread=0.05, seed=7, progress=None):
    from ..montecarlo import perturbed_rollouts, sample_parameters, success_rate
    p = prob.params
    pb, _ = sample_parameters({"robot": p["robot"], "act": p["act"]},
                              {k: spread for k in ms.ROBUST_SPREAD}, samples, seed)
    nominal = jax.tree_util.tree_map(
        lambda a: jnp.broadcast_to(jnp.asarray(a, float), (samples,) + jnp.shape(a)), p)
    params_b = {**nominal, "robot": pb["robot"], "act": pb["act"]}
    rates = {}
    for name, fb, guards in (("open_loop", False, None), ("feedback", True, (_swing_guard,))):
        ends, _, fired = perturbed_rollouts(prob, sol, params_b, feedback=fb, guards=guards,
                                            max_extra=int(0.2 * prob.num_steps[0]),
                                            return_events=True)
        y = jax.vmap(br.gripper)(jnp.asarray(ends[:, 0]), params_b["robot"])
        e = np.hypot(np.asarray(y[:, 0]) - float(p["target"][0]), np.asarray(y[:, 1]))[:, None]
        if guards is not None:
            e = np.where(fired, np.minimum(e, TOL), np.maximum(e, np.nextafter(TOL, 1)))
        rates[name] = success_rate(e, TOL)
    replans = []
    for key, d in _DELAYED.items():
        c = _law_only(prob, sol) if d is None else _controller(prob, sol, opts, d)
        ok = []
        for b in range(mpc_samples):
            n0 = len(c.replans)
            ok.append(swing_run(prob, sol, c, _pick(params_b, b))["grasped"])
            replans += c.replans[n0:]
        rates[key] = float(np.mean(ok))
        if progress:
            progress(f"swing {key}: {rates[key]}")
    return {"mismatch": spread, "samples": samples, "mpc_samples": mpc_samples, **rates,
            "replan_ms": replan_summary(replans)}, replans


# ---------------------------------------------------------------------- the whole study
FULL = {"ms_dt": 0.01, "ms_outer": ms.OUTER_CAP, "ms_samples": 200, "ms_mpc_samples": 200,
        "spreads": SPREADS, "ms_replan_period": None, "ms_max_iter": 20, "ms_grasp_weight": 100.0,
        "ms_replan_before": ((0, 4.0, 400, 100, 4),),
        "ms_replan_before_delayed": ((0, 5.0, 400, 100, 4),), "ms_lead": (2.5, 0.2, 0.2),
        "ms_lead_budget_delayed": 0.7,
        "ms_lead_undelayed": (1.5, 0.2, 0.2),
        "ms_period_steps": ((30, 1.2), 10, 10), "ms_period_budget": (5, 1),
        "ms_mpc_first": 0, "ms_controllers": EVENT_CONTROLLERS,
        "ms_min_remaining": 0.04,
        "ms_delay_clock": "cpu", "ms_estimate": True,
        "ms_period_lead_steps_delayed": (15, 10, 10),
        "magnitudes": (-400.0, -300.0, -200.0, -100.0, 100.0, 200.0, 300.0, 400.0),
        "push_phases": (0.0, 0.25, 0.5, 0.75, 0.9), "hops": 1000,
        "hop_amplitudes": (0.02, 0.05), "hop_seeds": (0, 1, 2), "hop_max_iter": 3,
        "hop_max_outer": 1, "hop_cycles": 2, "hop_delay_clock": "cpu",
        "hop_temporal_method": "quasi-newton", "ms_temporal_method": "quasi-newton",
        "ms_hessian_reuse": 0, "hop_hessian_reuse": 1000, "hop_final_resolve": False,
        "swing_N": 200,
        "swing_samples": 200, "swing_mpc_samples": 50}
QUICK = {**FULL, "ms_dt": 0.02, "ms_outer": 4, "ms_samples": 8, "ms_mpc_samples": 3,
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
    kept-grid re-plans ``ms_period_lead_steps_delayed`` steps ahead), each re-plan
    limited to ``ms_lead_budget_delayed`` of its lead and waiting for its
    ``ms_delay_clock`` time."""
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
                            lead_budget=cfg["ms_lead_budget_delayed"])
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
        mp, msol = multiswing_plan(cfg["ms_dt"], cfg["ms_outer"])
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
            controllers=tuple(cfg["ms_controllers"]))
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
                                          opts_delayed=delayed)
        res["mpc_options_hopping"] = _opts(opts)
        res["mpc_options_hopping_delayed"] = _opts(delayed)
        replans += r
    if "single_swing" in studies:
        opts = MPCOptions(max_iter=5, max_outer=1, replan_period=0.1, solver=bx.SOLVER_OPTIONS)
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
