r"""Brachiation parts of the robustness study (issue 16): the multi-swing with mismatched
parameters and the single swing with +-5 % mismatch, open loop, the time-indexed feedback
law and the receding-horizon controller (:mod:`stiffopt.mpc`) in the same event-based
simulator. Why each setting is what it is: :mod:`stiffopt.experiments.robustness` (the
whole study, its settings :data:`~stiffopt.experiments.robustness.FULL`) and
docs/choices.md.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..estimation import ParameterEstimator
from ..models import brachiator as br
from ..mpc import MPCController, MPCOptions, replan_summary
from ..problems import brachiation as bx
from ..simulate import EventPhase, simulate_events
from . import multiswing as ms
from .robustness_hopping import controller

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
def multiswing_plan(dt, max_outer, fine_outer=5, starts=ms.TEMPORAL_STARTS,
                    continuations=ms.CONTINUATIONS):
    """Algorithm 1 on the multi-swing at step ``dt``, chosen as ``reproduce multiswing``
    chooses its result: from the initialization chain at dt = 10 ms, one temporal solve
    (``max_outer`` timing steps) from each swing-up duration in ``starts`` (and the nominal
    one), the lowest-J one continued while it ends at its cap, at most ``continuations``
    times (:func:`~stiffopt.experiments.multiswing.continue_capped`), and of these the lowest J
    that ended ``CONVERGED``, else the lowest J
    (:func:`~stiffopt.experiments.multiswing.pick_result`). For ``dt`` < 10 ms that optimum,
    its controls held over the finer steps
    (:func:`~stiffopt.experiments.multiswing.refine_controls`), starts ``fine_outer`` timing
    steps at ``dt`` (coarse to fine). ``sol.info["plan_start"]`` names the start chosen,
    ``sol.info["plan_starts"]`` has each start's T1, Tf, J and status."""
    from ..temporal import solve_spatiotemporal
    coarse = max(dt, 0.01)
    mp, _, multi = ms.solve_chain(coarse)
    sols = ms.timing_candidates(mp, multi, starts, max_outer, continuations)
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
                     estimate=False, mpc_first=0, controllers=EVENT_CONTROLLERS,
                     lookahead_steps=None):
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
    :data:`EVENT_CONTROLLERS` run event-based (the others are left out of the result).
    ``lookahead_steps``: the MPCs' step counts of the phases after the one re-planned
    (:class:`~stiffopt.mpc.MPCController`; ``None``: the plan's)."""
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
        c = _law_only(mp, sol, opts.reference) if d is None else controller(
            mp, sol, opts if (opts_delayed is None or not d) else opts_delayed, d,
            params=plan_params, estimator=multiswing_estimator(mp) if estimate else None,
            lookahead_steps=lookahead_steps)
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


SWING_HORIZON = 1.3
"""A single swing under the MPC is simulated to this many times its planned duration (the
re-timed grasp may come later than planned)."""


def swing_run(prob, sol, ctrl, params, disturbance=None):
    """One single swing under ``ctrl`` (an :class:`MPCController`, reset here) on the robot
    ``params``; the hand closes at the closest approach within 1 cm of the bar, no earlier
    than half the planned swing. Returns ``{"grasped", "t_grasp", "planned_T"}``."""
    from ..hybrid import initial_state
    ctrl.reset()
    ph = [EventPhase(prob.phases[0].dynamics, _swing_guard, 1.0, None)]
    x0 = np.asarray(initial_state(prob, prob.data()), float)
    sim = simulate_events(ph, x0, ctrl.policy, params, t_end=SWING_HORIZON * sol.final_time,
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
        c = _law_only(prob, sol) if d is None else controller(prob, sol, opts, d)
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
