r"""Multi-phase brachiation of paper Sect. 5: the experiment
(problem: :mod:`stiffopt.problems.multiswing`).

Initialization (no stored control sequence): the swing-up's initial controls come from
simulating an energy-pumping law on the model, ``u1 = -(pi/2) tanh(3 dq1)``, ``u2 = 0.8``
(it brings the link energy from -8.52 J to about -5.5 J, the energy of the grasp posture,
in 5.2 s). The swing-up is then optimized alone (bar 1 as terminal cost), and that
solution, with zero controls for the two swings, starts the multi-phase optimization.
These solves run at dt = 10 ms (``COARSE_DT``); for the experiment's dt = 5 ms the
multi-phase optimum, its controls held over two 5 ms steps each, starts a last solve at
5 ms (coarse to fine, :func:`solve_chain`). The 1040-step swing-up's valley of J is long
and rugged: solved at 5 ms from the pumping law the chain ran to its caps (J 71.1 after
1000 iterations, 99.7 with the former absolute regularization after 400), coarse to fine
it ends ``CONVERGED`` at J 47.87 (docs/findings.md). The other joint-limit weights
(100, 1000) start from the w_q = 300 optimum (a continuation in the weight: J 43.15 /
60.75); from their own chains they end in poorer local optima (67.93 / 69.23), also
reported.

Discretization: RK4 with dt = 5 ms (N = 1040, 140, 160 at the nominal times 5.2, 0.7,
0.8 s); ``--quick`` uses dt = 10 ms.

Temporal optimization (full run): at dt = 5 ms from the nominal times with the fixed-time
solution, and coarse to fine from the dt = 10 ms temporal optimum of each swing-up duration
in ``starts`` (5.0, 5.2 = nominal, 5.4 s; its durations, and its controls held over two
5 ms steps each). The lowest-J dt = 5 ms solve, where it ended at its outer cap, is
continued from where it stopped while it does, at most :data:`CONTINUATIONS` times
(:func:`continue_capped`). The result (:func:`pick_result`) is the lowest J among the
dt = 5 ms solves that ended ``CONVERGED``, else the lowest J of all; all are reported. Why
not simply the lowest J: J*(T1, T2, Tf) is rugged, and an outer loop at its cap only bounds the local
optimum it is creeping towards. From T1 = 5.2 s the dt = 10 ms outer loop lowers J from
47.7 to 41.5 in 5 iterations, then creeps along T1 (about 1e-3 per iteration, its gradient
in log T1 -1.4 to -7, far from stationary) and, given 400 iterations, stops ``NO_PROGRESS``
after 195 at T1 = 5.476 s, J 41.287, where the start from T1 = 5.4 s also ends: a kink of
J*, not a stationary point. The start from T1 = 5.0 s converges (dt = 10 ms: J 41.555; its
refinement: J 41.702, ``CONVERGED`` in 23 outer iterations, Tf = 6.715 s), 0.26 % above the
lowest capped J (41.594, Tf = 6.912 s) and more robust to parameter mismatch with the
feedback law (docs/findings.md). Since the inner solves converge (issue 15) the start from
T1 = 5.4 s goes further: its refinement stops at the cap at J 39.98 still descending, and
its continuation ends ``CONVERGED`` at T1, T2, Tf = 5.807, 6.626, 7.431 s, J 39.970: the
result (session 9 run, docs/findings.md). At dt = 10 ms the same start, continued twice,
ends ``CONVERGED`` at 5.809, 6.627, 7.432 s, J 39.783: IPOPT's optimum at that step
(39.78 at the same times to 1 ms, ``benchmarks/casadi_multiswing.py``).
"""
from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ..hybrid import HybridProblem
from ..models import brachiator as br
from ..problems.brachiation import gripper_offset
from ..problems.multiswing import *  # noqa: F401,F403 (the problem, re-exported)
from ..problems.multiswing import (COARSE_DT, PAPER, SOLVER_OPTIONS, T_NOMINAL, W_Q,
                                   grasp_errors, handhold, multiswing_problem, params,
                                   pumping_controls, steps, swingup_problem)


@lru_cache(maxsize=4)
def _chain_at(dt, w_q, options):
    """Pumping law -> swing-up alone -> multi-phase at step ``dt`` (no refinement); cached:
    the full experiment starts both its fixed-time and its temporal solves from it."""
    from ..solver import solve
    mp, u_init, s0 = chain_start(dt, w_q, options)
    return mp, u_init, solve(mp, u_init, options=options), s0


def chain_start(dt=0.005, w_q=W_Q, options=SOLVER_OPTIONS):
    """The chain's first two links: the swing-up solved alone from the pumping law, then the
    multi-phase problem's start (its controls, zeros after them). Returns ``(problem,
    u_init, swing-up solution)``."""
    from ..solver import solve
    sp = swingup_problem(dt, w_q)
    s0 = solve(sp, pumping_controls(sp.num_steps[0], T_NOMINAL[0]), options=options)
    mp = multiswing_problem(dt, w_q)
    u_init = [s0.u[0], np.zeros((mp.num_steps[1], 2)), np.zeros((mp.num_steps[2], 2))]
    return mp, u_init, s0


def solve_chain(dt=0.005, w_q=W_Q, verbose=False, options=SOLVER_OPTIONS, coarse=COARSE_DT):
    """Initialization chain (module doc): pumping law -> swing-up alone -> multi-phase, at
    step ``coarse`` where ``dt`` is finer (then refined to ``dt`` and solved again there:
    coarse to fine; ``coarse=None``: every solve at ``dt``).

    Returns ``(problem, u_init, solution)`` at ``dt``; ``u_init`` (the swing-up's controls
    and zeros, refined to ``dt``) is the start the sequential comparison shares, and
    ``solution.info["chain"]`` has the status, J and iterations of the chain's solves."""
    from ..solver import solve
    fine = coarse is not None and dt < coarse - 1e-12
    mq, u_init, multi, s0 = _chain_at(coarse if fine else dt, float(w_q), options)
    chain = {"dt": coarse if fine else dt, "swing-up alone": _brief(s0),
             "multi-phase": _brief(multi)}
    if fine:
        mp = multiswing_problem(dt, w_q)
        u_init = refine_controls(u_init, mq, mp)
        multi = solve(mp, refine_controls(multi.u, mq, mp), options=options, verbose=verbose)
        chain["refined multi-phase"] = _brief(multi)
        mq = mp
    multi.info["chain"] = chain
    return mq, u_init, multi


def _brief(sol):
    return {"status": sol.status.name, "J": sol.cost, "iterations": sol.iterations}


TEMPORAL_STARTS = (5.0, 5.2, 5.4)
"""Swing-up durations [s] the temporal solves start from (module doc; with the nominal one)."""


def run_multiswing(quick: bool = False, verbose: bool = False, weights=(100.0, 300.0, 1000.0),
                   starts=TEMPORAL_STARTS, samples=None) -> dict:
    """Sect. 5.2: fixed-time sequential vs multi-phase, then temporal optimization, the
    state-triggered grasp simulation and the model-mismatch study.

    Full mode (dt = 5 ms) also reports J for several joint-limit weights at the nominal
    times, and refines the dt = 10 ms temporal optima from the swing-up durations ``starts``
    (and the nominal one) to dt = 5 ms (module doc).
    """
    from ..sequential import solve_sequential
    from ..simulate import replay
    from ..solver import solve
    from ..temporal import solve_spatiotemporal
    dt = COARSE_DT if quick else 0.005
    mp, u_init, multi = solve_chain(dt, W_Q, verbose)
    seq, _ = solve_sequential(mp, u_init, options=SOLVER_OPTIONS)
    temporal = temporal_options(8 if quick else OUTER_CAP)
    direct = solve_spatiotemporal(mp, [np.asarray(u) for u in multi.u], temporal=temporal,
                                  options=SOLVER_OPTIONS, verbose=verbose)
    fines, coarse_runs = {"nominal times": direct}, {}
    if not quick:
        # coarse to fine: the dt = 10 ms temporal optimum from each swing-up duration in
        # ``starts`` (and the nominal one), its controls held over two 5 ms steps each,
        # starts a temporal solve at dt = 5 ms (module doc: which one is the result)
        mq, _, mq_multi = solve_chain(COARSE_DT, W_Q)
        coarse_runs = temporal_starts(mq, mq_multi, starts, OUTER_CAP)
        for T1, c in coarse_runs.items():
            fines[f"coarse to fine from T1 = {T1:g} s"] = solve_spatiotemporal(
                mp, refine_controls(c.u, mq, mp), temporal=temporal, options=SOLVER_OPTIONS,
                durations=c.durations, verbose=verbose)
        fines = continue_capped(mp, fines, OUTER_CAP)
    start = pick_result(fines)
    full = fines[start]
    rep_ol = replay(mp, full)
    rep_fb = replay(mp, full, feedback=True)

    def errs_of(xs):
        return grasp_errors(xs, mp)

    res = {"T_switch": full.switching_times.tolist(), "T_f": full.final_time, "J": full.cost,
           "grasp_errors_m": grasp_errors(full, mp), "status": full.status.name,
           "outer_iterations": full.info.get("outer_iterations"),
           "inner_iterations": full.iterations,
           "replay_open_loop_errors_m": errs_of(rep_ol.x),
           "replay_feedback_errors_m": errs_of(rep_fb.x),
           "fixed_times": {
               "T": np.cumsum(T_NOMINAL).tolist(),
               "sequential": {"J": seq.cost, "final_error_m": grasp_errors(seq, mp)[-1],
                              "errors_m": grasp_errors(seq, mp), "status": seq.status.name},
               "multiphase": {"J": multi.cost, "final_error_m": grasp_errors(multi, mp)[-1],
                              "max_error_m": max(grasp_errors(multi, mp)),
                              "errors_m": grasp_errors(multi, mp), "status": multi.status.name,
                              "iterations": multi.iterations, "chain": multi.info["chain"]}},
           "grasp_servo_state": {
               "sequential": [np.asarray(seq.x[j][-1][4:8]).tolist() for j in range(3)],
               "multiphase": [np.asarray(multi.x[j][-1][4:8]).tolist() for j in range(3)]},
           "dt": dt, "w_q": W_Q, "paper": PAPER,
           "start": start}

    def summary(sol, prob):
        return {"T_switch": sol.switching_times.tolist(), "T_f": sol.final_time, "J": sol.cost,
                "errors_m": grasp_errors(sol, prob), "status": sol.status.name,
                "outer_iterations": sol.info.get("outer_iterations"),
                "inner_iterations": sol.iterations}
    res["temporal_starts"] = {name: summary(sol, mp) for name, sol in fines.items()}
    for T1, c in coarse_runs.items():
        res["temporal_starts"][f"coarse (dt 10 ms) from T1 = {T1:g} s"] = summary(c, mq)
    res["state_triggered"], res["robustness"], rob_raw = analyze(mp, full, quick, samples)
    if not quick:
        wq = []
        for w in weights:
            if w == W_Q:
                wq.append({"w_q": w, "start": "own chain", **_fixed_row(multi, mp)})
                continue
            # from the w_q = 300 optimum (a continuation in the weight), and for comparison
            # from the weight's own initialization chain
            p2 = multiswing_problem(dt, w)
            m2 = solve(p2, [np.asarray(u) for u in multi.u], options=SOLVER_OPTIONS)
            p3, _, m3 = solve_chain(dt, w)
            wq.append({"w_q": w, "start": f"w_q = {W_Q:g} optimum", **_fixed_row(m2, p2),
                       "own_chain": _fixed_row(m3, p3)})
        res["penalty_weights"] = wq
        alt = []
        for T1, s in coarse_runs.items():
            alt.append({"T1_start": T1, "dt": COARSE_DT, "T_switch": s.switching_times.tolist(),
                        "T_f": s.final_time, "J": s.cost, "errors_m": grasp_errors(s, mq),
                        "status": s.status.name})
        res["other_starts"] = alt
    return {"results": res, "full": full, "multi": multi, "sequential": seq, "problem": mp,
            "robustness_raw": rob_raw}


OUTER_CAP = 40
"""Outer iterations of the full run's temporal solves (each start; ``--quick``: 8)."""


def temporal_options(max_outer):
    """The outer-loop options of every multi-swing temporal solve (trust radius 0.05 in log
    duration, tol 1e-5), with ``max_outer`` timing steps."""
    from ..temporal import TemporalOptions
    return TemporalOptions(trust_radius=0.05, tol=1e-5, max_outer=max_outer)


def temporal_starts(problem, multi, starts, max_outer) -> dict:
    """``{T1: Solution}``: Algorithm 1 (``max_outer`` timing steps) from the fixed-time
    multi-phase solution ``multi``, once from each swing-up duration in ``starts`` and the
    nominal one (the other phases at their nominal durations)."""
    from ..temporal import solve_spatiotemporal
    temporal = temporal_options(max_outer)
    return {T1: solve_spatiotemporal(problem, [np.asarray(u) for u in multi.u], temporal=temporal,
                                     options=SOLVER_OPTIONS, durations=(T1,) + T_NOMINAL[1:])
            for T1 in sorted({T_NOMINAL[0], *starts})}


CONTINUATIONS = 8
"""At most this many continuations of the lowest-J capped temporal solve
(:func:`continue_capped`). 8, not 3 (session 31): the start from T1 = 5.4 s converges after
one continuation with this code, but after four with a program that differs only in its
rounding (the fixed-time solve compiled as a loop of iterations: 41.44, 41.25, 39.979,
39.9698 at the cap, then 39.9696 ``CONVERGED`` at the same times to 1 ms); with 3 the result
fell to another start's 41.580. A continuation that ends below its cap stops the chain, so
the extra allowance costs nothing where it is not needed."""


def continue_capped(problem, solutions: dict, max_outer, times=CONTINUATIONS) -> dict:
    """``solutions`` (``{name: Solution}`` of temporal solves of ``problem``) and, where the
    lowest J of all ended at its outer cap (``MAX_ITERATIONS``), that solve continued from
    where it stopped (its durations and controls, ``max_outer`` more timing steps, a fresh
    quasi-Newton model), again while the continuation ends at its cap, at most ``times``
    times: ``"<name>, continued"``, ``"<name>, continued x2"``, ... An outer loop at its cap
    only bounds the local optimum it is creeping towards (module doc); continuing the most
    promising one costs one start, raising every start's cap costs all of them."""
    from ..status import Status
    from ..temporal import solve_spatiotemporal
    out = dict(solutions)
    temporal = temporal_options(max_outer)
    root = min(out, key=lambda n: out[n].cost)
    cur = out[root]
    for k in range(1, times + 1):
        if cur.status != Status.MAX_ITERATIONS:
            break
        cur = solve_spatiotemporal(problem, [np.asarray(u) for u in cur.u], temporal=temporal,
                                   options=SOLVER_OPTIONS, durations=cur.durations)
        out[f"{root}, continued" + (f" x{k}" if k > 1 else "")] = cur
    return out


def timing_candidates(problem, multi, starts, max_outer, times=CONTINUATIONS) -> dict:
    """``{"T1 = ... s": Solution}``: :func:`temporal_starts` with the lowest-J capped one
    continued (:func:`continue_capped`, at most ``times`` times), the candidates of
    :func:`pick_result` at one step (the robustness study's plan,
    ``benchmarks/casadi_multiswing.py --rule``)."""
    return continue_capped(problem, {f"T1 = {T1:g} s": s for T1, s in temporal_starts(
        problem, multi, starts, max_outer).items()}, max_outer, times)


def pick_result(solutions: dict) -> str:
    """Name of the temporal result among ``{name: Solution}``: the lowest J of those that
    ended ``CONVERGED`` (a verified stationary timing), else the lowest J of all (an outer
    loop at its cap has only an upper bound of the local optimum it was still creeping
    towards; module doc)."""
    from ..status import Status
    done = [n for n, s in solutions.items() if s.status == Status.CONVERGED]
    return min(done or list(solutions), key=lambda n: solutions[n].cost)


def _fixed_row(sol, prob):
    return {"J_fixed_times": sol.cost, "status": sol.status.name,
            "iterations": sol.iterations, "errors_m": grasp_errors(sol, prob)}


def refine_controls(us, coarse: HybridProblem, fine: HybridProblem):
    """Controls of ``coarse`` on the grid of ``fine`` (zero-order hold: each coarse step's
    control over the fine steps it covers); the step counts must divide."""
    out = []
    for u, nc, nf in zip(us, coarse.num_steps, fine.num_steps):
        if nf % nc:
            raise ValueError(f"refine_controls: {nf} fine steps do not divide into {nc}")
        out.append(np.repeat(np.asarray(u), nf // nc, axis=0))
    return out


def analyze(mp, full, quick=False, samples=None):
    """Simulations of an optimized movement: state-triggered grasps (both grasp models)
    and the model-mismatch study. Returns ``(state_triggered, robustness, raw errors)``."""
    samples = (20 if quick else 200) if samples is None else samples
    st = {m: event_grasp_simulation(mp, full, mode=m) for m in GRASP_MODES}
    rob, raw = robustness_study(mp, full, samples=samples,
                                spreads=(0.01, 0.05) if quick else (0.005, 0.01, 0.02, 0.05, 0.1),
                                timings_ms=(10.0,) if quick else (5.0, 10.0, 20.0))
    return st, rob, raw


def _grasp_guard(robot_key, j, radius, mode):
    """Guard of phase ``j`` (crosses zero upwards at the grasp).

    ``"closest"``: the gripper's radial velocity ``e . de/dt`` relative to bar ``j`` while
    the bar is within ``radius`` (-1 outside): the hand closes at the closest approach.
    ``"reach"``: ``radius^2 - |e|^2``: the hand closes as soon as the bar is within reach.
    """
    def guard(x, p):
        y = br.gripper(x, p[robot_key])
        e = gripper_offset(x, p[robot_key], jnp.array([p["d"][j], 0.0]))
        if mode == "reach":
            return radius ** 2 - e @ e
        return jnp.where(e @ e < radius ** 2, e @ y[2:], -1.0)
    return guard


ROBOT_OF_PHASE = ("robot", "robot_flipped", "robot")
GRASP_RADIUS = 0.01
GRASP_MODES = ("closest", "reach")


@lru_cache(maxsize=None)
def grasp_guards(radius=GRASP_RADIUS, mode="closest"):
    """The three phases' grasp guards (cached: the batched rollout compiles once per radius)."""
    if mode not in GRASP_MODES:
        raise ValueError(f"mode: expected one of {GRASP_MODES}, received {mode!r}")
    return tuple(_grasp_guard(ROBOT_OF_PHASE[j], j, radius, mode) for j in range(3))


def event_grasp_simulation(problem, sol, radius=GRASP_RADIUS, mode="closest"):
    """State-triggered grasps: the feedback law on the continuous model (DOP853), each
    hand closing by the state (``mode`` of :func:`grasp_guards`: at the gripper's closest
    approach to its bar within ``radius``, or as soon as the bar is within ``radius``; no
    earlier than half the planned phase), not at the planned instant; the next phase's law
    is re-indexed from that event and sampled at the plan's control rate.

    Returns per grasp whether it happened, its time, the planned time and the gripper's
    speed there; success when all three happen.
    """
    from ..simulate import EventPhase, simulate_events
    p = sol.params if sol.params is not None else problem.params
    guards = grasp_guards(radius, mode)
    phases = [EventPhase(problem.phases[j].dynamics, guards[j], 1.0, handhold if j < 2 else None)
              for j in range(3)]
    dts = sol.durations / np.asarray(problem.num_steps)
    planned = np.cumsum(sol.durations)
    sim = simulate_events(phases, np.asarray(problem.x0, dtype=float), sol.policy, p,
                          t_end=planned[-1] + 0.2 * sol.durations[-1], max_events=3,
                          control_dt=tuple(dts), arm_after=tuple(0.5 * sol.durations))
    grasps = []
    for j in range(3):
        if j >= len(sim["events"]):
            grasps.append({"bar": j + 1, "grasped": False, "t": None,
                           "t_planned": float(planned[j]), "speed_m_s": None,
                           "error_m": None})
            break
        y = np.asarray(br.gripper(jnp.asarray(sim["event_states"][j]), p[ROBOT_OF_PHASE[j]]))
        grasps.append({"bar": j + 1, "grasped": True, "t": float(sim["events"][j][0]),
                       "t_planned": float(planned[j]), "speed_m_s": float(np.hypot(*y[2:])),
                       "error_m": float(np.hypot(y[0] - float(p["d"][j]), y[1]))})
    return {"radius_m": radius, "mode": mode, "grasps": grasps,
            "success": bool(len(grasps) == 3 and all(g["grasped"] for g in grasps))}


ROBUST_SPREAD = ("robot.m1", "robot.m2", "robot.I1", "robot.I2", "robot.d1", "robot.d2",
                 "act.alpha1", "act.alpha2", "act.kappa")


def robustness_study(problem, sol, samples=200, spreads=(0.005, 0.01, 0.02, 0.05, 0.1),
                     timings_ms=(5.0, 10.0, 20.0), seed=0, tol=GRASP_RADIUS):
    """Model-mismatch study (paper Sect. 7's future work), batched with ``vmap``.

    Parameter mismatch: masses, inertias, joint friction, servo bandwidths and the spring
    constant scaled by independent ``U(1 - s, 1 + s)`` factors for each spread ``s`` (the
    flipped subsystem follows the same perturbed robot). Timing mismatch: every grasp
    instant moved by a whole number of control steps drawn uniformly within ``+-t`` ms.
    Open-loop commands and the feedback law run on every sample (RK4, two sub-steps per
    control interval, time-based switching), and for parameter mismatch also the feedback
    law with state-triggered grasps (each hand closes at the gripper's closest approach
    within ``tol``, as in :func:`event_grasp_simulation`); a sample succeeds when all three
    grasps are within ``tol`` of their bars (for state-triggered grasps: when all three
    happen). Returns the summary rows and the raw ``(samples, 3)`` grasp errors of each case.
    """
    from ..montecarlo import perturbed_rollouts, sample_parameters, success_rate
    p = problem.params
    nominal = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a, float),
                                                                (samples,) + jnp.shape(a)), p)
    dt = float(np.min(sol.durations / np.asarray(problem.num_steps)))

    def errors(ends, params):
        out = []
        for j in range(3):
            y = jax.vmap(br.gripper)(jnp.asarray(ends[:, j]), params[ROBOT_OF_PHASE[j]])
            out.append(np.hypot(np.asarray(y[:, 0]) - float(p["d"][j]), np.asarray(y[:, 1])))
        return np.stack(out, axis=1)

    cases = [("nominal", 0.0, nominal, None)]
    for i, s in enumerate(spreads):
        pb, _ = sample_parameters({"robot": p["robot"], "act": p["act"]},
                                  {k: s for k in ROBUST_SPREAD}, samples, seed + i)
        cases.append(("parameters", s, {**nominal, "robot": pb["robot"], "act": pb["act"],
                                        "robot_flipped": br.flipped(pb["robot"])}, None))
    for i, t_ms in enumerate(timings_ms):
        k = int(round(t_ms * 1e-3 / dt))
        shifts = np.random.default_rng(seed + 100 + i).integers(-k, k + 1, size=(samples, 3))
        cases.append(("timing", t_ms, nominal, shifts))
    rows, raw = [], {}
    extra = int(0.2 * min(problem.num_steps))
    for kind, size, params_b, shifts in cases:
        modes = [("open loop", False, None), ("feedback", True, None)]
        if kind != "timing":
            modes.append(("feedback, state-triggered", True, grasp_guards(tol, "closest")))
        for mode, fb, guards in modes:
            ends, _, fired = perturbed_rollouts(problem, sol, params_b, feedback=fb,
                                                shifts=shifts, guards=guards, max_extra=extra,
                                                return_events=True)
            e = errors(ends, params_b)
            if guards is not None:      # a grasp that happened is within reach by definition
                e = np.where(fired, np.minimum(e, tol), np.maximum(e, np.nextafter(tol, 1)))
            raw[(kind, size, mode)] = e
            mx = np.nan_to_num(e.max(axis=1), nan=np.inf)
            rows.append({"perturbation": kind, "size": size, "controller": mode,
                         "success_rate": success_rate(e, tol),
                         "grasp_success_rates": np.mean(np.nan_to_num(e, nan=np.inf) <= tol,
                                                        axis=0).tolist(),
                         "median_max_error_m": float(np.median(mx))})
    return {"samples": samples, "spreads": list(spreads), "timings_ms": list(timings_ms),
            "control_dt_s": dt, "tol_m": tol, "parameters": list(ROBUST_SPREAD), "seed": seed,
            "rows": rows}, raw
