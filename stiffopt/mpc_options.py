"""The settings of the receding-horizon controller (:mod:`stiffopt.mpc`) and its records.

:class:`MPCOptions` are the controller's budget, re-planning schedule and delay model;
:func:`resolve` checks them against the movement and its plan before anything runs (a bad
value raises ``ValueError`` naming the option, the expected and the received value) and
returns the per-phase schedule; :class:`Replan` is the record of one re-plan (when, from
where, what it cost, how long it took).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple, Optional

import numpy as np

from .checks import invalid, is_integer, is_number
from .hybrid import HybridProblem
from .ilqr import ILQROptions, Status
from .shortened import REFERENCES
from .solution import Solution


class MPCOptions(NamedTuple):
    """Settings of the receding-horizon controller.

    Attributes:
        max_iter: iLQR iterations per inner solve of a re-plan (budget).
        max_outer: outer (timing) iterations of Algorithm 1 per re-plan (budget).
        time_budget_s: seconds per re-plan on ``delay_clock``'s clock, polled within the
            inner solves (``None``: off).
        lead_budget: a re-plan that plans ``lead`` seconds ahead (``lead``,
            ``period_lead_steps``) stops after this fraction of its lead (with
            ``time_budget_s``: the smaller; ``None``: off): with ``apply_delay``, a plan
            then takes over when it was planned to, with the best iterate reached by then.
        replan_period: re-plan every this many seconds within a phase (``None``: at events
            only); one value, or one per phase (``None`` entries: none in that phase).
        period_steps: re-plan every ``P`` steps of the newest plan's grid within a phase, the
            rest of the phase on the steps left. One ``P``, or one entry per phase: ``P``,
            ``(P, S)`` (only in the last ``S`` seconds of the phase: the first such re-plan
            keeps the plan's steps within ``S``) or ``None`` (none). The grid is kept, so
            the shifted warm start is the plan's own controls, where ``replan_period``
            spreads the plan's step count over the time left and resamples them (on the multi-swing a re-plan 0.23 s
            into swing 2, from the plan's own state, then had a warm start of model cost 539
            against 22.7 on the kept grid). Each step count is a shortened problem of its
            own, compiled by :meth:`~stiffopt.mpc.MPCController.warmup`. These re-plans use ``period_budget`` too.
        period_budget: ``(max_iter, max_outer)`` of the periodic re-plans (``None``: those of
            every re-plan); ``max_outer = 0`` keeps the planned remaining durations (a
            fixed-time iLQR re-plan, :func:`~stiffopt.solve`, no timing step): frequent cheap
            re-plans between the timing re-plans at events and ``replan_before``.
        replan_at_events: re-plan when a phase starts (switching event); a tuple of phase
            indices re-plans only when those phases start.
        apply_delay: apply each new plan only after its measured compute time.
        min_remaining: the current phase's remaining duration is at least this fraction of
            its planned duration (a phase running late keeps a short horizon to re-time);
            a periodic re-plan due when less than that is left, and the phase is not yet
            late, is skipped: stretching the few steps left to that floor would move the
            coming event (measured on the multi-swing: a re-plan 88 ms before the planned
            grasp got a 0.56 s horizon, its cost 5311 against the plan's 43).
        trust_radius: outer trust radius (log-duration units) of the re-plans.
        solver: base :class:`~stiffopt.ILQROptions` (``max_iter`` is replaced).
        reference: the law's reference state between a plan's nodes when it is sampled
            faster than its grid: ``"hold"`` (the node's state, as
            :meth:`~stiffopt.Solution.policy`) or ``"interpolate"`` (linear between the
            step's two nodes, :func:`~stiffopt.shortened.sampled_law`).
        lead: (one, or one per phase) plan from the state predicted this many seconds ahead (the newest plan's law
            run on the model from the measured state) and apply the plan at that instant,
            or when its computation ends if later (``None``: plan from the measured state):
            with ``apply_delay``, a plan computed in less than ``lead`` then starts where
            and when it was planned to, instead of from a state already ``compute`` old.
            Not for the re-plans of ``period_steps``, which keep the plan's grid (their
            lead is ``period_lead_steps``).
        period_lead_steps: the re-plans of ``period_steps`` plan from the state predicted
            this many of the newest plan's steps ahead (one ``k``, or one per phase;
            ``None`` or 0: from the measured state), the rest of the phase on the steps left
            after them: a lead that is a whole number of steps, so the grid is kept. With
            ``apply_delay`` a plan computed in less than ``k`` steps takes over at the node
            it starts from; without a lead it takes over ``compute`` late, from a state it
            did not plan from. Each step count is compiled by :meth:`~stiffopt.mpc.MPCController.warmup`.
        period_pipelined: with ``period_lead_steps`` ``k <= P``, a re-plan of
            ``period_steps`` is due ``P`` steps after the newest one was *requested*
            (each computed while the plan before it runs), instead of ``P`` steps after the
            newest plan *starts* (``False``, default): with ``k = P`` the default re-plans
            every ``2P`` steps, this every ``P``. Twice as many step counts compile in
            :meth:`~stiffopt.mpc.MPCController.warmup`. Not the studies' default: on the
            multi-swing's delayed MPC it gained 8 of 100 robots on one machine and lost 5
            on another, neither significant (docs/findings.md, sessions 28-29).
        delay_clock: the compute time ``apply_delay`` waits for: ``"wall"`` (elapsed
            time) or ``"cpu"`` (the process's CPU time over the re-plan, what it takes on
            a core of its own: on a CPU shared by several processes the wall time
            measures the others' load; XLA threads count together, so never less than
            the work done).
        replan_before: ``((phase, s[, steps[, max_iter[, max_outer]]]), ...)``: re-plan once
            when the plan's time left in ``phase`` falls to ``s`` seconds, the rest of the
            phase on ``steps`` steps where given (a shortened problem of its own, compiled
            by :meth:`~stiffopt.mpc.MPCController.warmup`; without, or ``None``, the newest plan's step count), with a
            budget of its own where given (``max_iter`` iterations per inner solve,
            ``max_outer`` outer steps, default ``max_outer``; without, those of an event
            re-plan): an early re-plan of the whole rest needs more than a grasp re-plan. Late in a long phase
            the kept step count is a fine grid, expensive to solve: the multi-swing's
            swing-up keeps 589 steps, 1.2 s before the grasp a 2 ms grid. A periodic
            re-plan early in it stretched 10 ms steps to 9 ms and its warm start cost 3
            times the plan's.
        temporal_method: how a re-plan with a timing step (``max_outer >= 1``) re-times:
            ``"quasi-newton"`` (Algorithm 1's outer loop: ``max_outer`` outer steps, each
            with an inner solve of at most ``max_iter`` iterations) or ``"joint"`` (one
            iLQR over the controls and the remaining durations together,
            :mod:`stiffopt.temporal.joint`: ``max_iter`` iterations in all, each moving
            both, each duration within a factor ``exp(trust_radius * max_outer)`` of the
            warm start's, the reach of ``max_outer`` trust-region steps). Unbounded, the
            hopper's two-cycle re-plans stretched the stance from 86 to 128 ms for a lower
            cost within the horizon and fell after the next push (measured).
        hessian_reuse: after a re-plan that computed the exact Hessian of :math:`J^*` for
            its first timing step, this many re-plans of the same suffix (the same phases
            left, on any step count) start their quasi-Newton matrix from the newest one's
            (``Solution.info["outer_hessian"]``, ``TemporalOptions.initial_hessian``): their
            first outer derivatives are the gradient only. 0 (default): every re-plan
            computes it. Cleared by :meth:`~stiffopt.mpc.MPCController.reset`, so a run does not depend on the runs
            before it. ``"quasi-newton"`` re-plans only. On the hopper's two-cycle
            re-plans it cut the first outer derivatives from 14 to 6.3 ms (docs/findings.md,
            session 22).
        final_resolve: a timing re-plan (``"quasi-newton"``) whose kept inner solve ended
            before the full tolerance (at its ``max_iter``, as most do) solves it again, up
            to ``max_iter`` more iterations, before its gains (default); ``False`` takes its
            gains at the kept iterate (``TemporalOptions.final_resolve``): fewer iterations
            per re-plan, less compute.
    """

    max_iter: int = 10
    max_outer: int = 2
    time_budget_s: Optional[float] = None
    replan_period: Any = None
    period_budget: Optional[tuple] = None
    period_steps: Any = None
    replan_at_events: Any = True
    apply_delay: bool = False
    min_remaining: float = 0.1
    trust_radius: float = 0.05
    solver: ILQROptions = ILQROptions()
    reference: str = "hold"
    lead: Optional[float] = None
    period_lead_steps: Any = None
    period_pipelined: bool = False
    replan_before: tuple = ()
    delay_clock: str = "wall"
    temporal_method: str = "quasi-newton"
    lead_budget: Optional[float] = None
    hessian_reuse: int = 0
    final_resolve: bool = True


@dataclass
class Replan:
    """One re-plan: when, from where, what it cost.

    Attributes:
        clock: simulated time of the request [s] (for an event's re-plan: the clock the
            controller computes from the phases it has seen, which may lag the simulator's
            event time by up to one control step, see :mod:`stiffopt.mpc`); phase: global
            phase index; cycle: cycle
        count (repeating movements); t_in_phase: time into the phase [s]; compute_s: wall
        time of the whole re-plan [s] (the estimator's update, the prediction, the warm
        start and the solve); status: the solve's :class:`~stiffopt.Status`;
        budget_exhausted: the budget ended before convergence (best iterate used);
        cost: the plan's cost; warm_cost: the cost of the shifted previous plan's closed-loop
        rollout (what keeping the old law would give on the model); applied_at: clock
        when the plan took over (``None`` if superseded first); lead: how far ahead of
        the request the plan starts [s] (``options.lead``; 0 where the phase ends first
        or the prediction diverged, told apart by ``prediction_failed``);
        cpu_s: the process's CPU time over the re-plan [s]; periodic: a re-plan of
        ``options.replan_period`` or ``options.period_steps`` (with
        ``options.period_budget``); timed_out: its time limit (``time_budget_s``,
        ``lead_budget``) ended it (then also ``budget_exhausted``); hessian_reused: it
        started its quasi-Newton matrix from an earlier re-plan's (``hessian_reuse``);
        prediction_failed: the state predicted ``lead`` ahead was not finite, so the
        re-plan planned from the measured state instead.
    """

    clock: float
    phase: int
    cycle: int
    t_in_phase: float
    compute_s: float
    status: Status
    budget_exhausted: bool
    cost: float
    warm_cost: float
    applied_at: Optional[float] = None
    lead: float = 0.0
    cpu_s: Optional[float] = None
    periodic: bool = False
    timed_out: bool = False
    hessian_reused: bool = False
    prediction_failed: bool = False


def _per_phase(name: str, what: str, received, problem: HybridProblem) -> ValueError:
    """The error of an option given as one value or one per phase (to ``raise``)."""
    return invalid(f"options.{name}", f"None, or one or {problem.num_phases} (one per phase) "
                   f"{what}", received)


def resolve(options: MPCOptions, problem: HybridProblem, plan: Solution):
    """``(periods, steps_of, lead_steps)``: ``options`` checked against ``problem`` and its
    ``plan``, and its per-phase schedule: ``replan_period`` per phase (``None``: no
    periodic re-plan there), ``period_steps`` per phase as ``(P, K0)`` (or ``None``) and
    ``period_lead_steps`` per phase.

    Raises:
        ValueError: naming the option, the expected and the received value.
    """
    if not isinstance(options, MPCOptions):
        raise ValueError(f"options: expected stiffopt.MPCOptions, received "
                         f"{type(options).__name__}")
    o = options
    if not (is_integer(o.max_iter, 1) and is_integer(o.max_outer, 1)):
        raise ValueError(f"options.max_iter / max_outer: expected integers >= 1, received "
                         f"{o.max_iter!r} / {o.max_outer!r}")
    if not isinstance(o.apply_delay, (bool, np.bool_)):
        raise ValueError(f"options.apply_delay: expected True or False, received "
                         f"{o.apply_delay!r}")
    if not isinstance(o.solver, ILQROptions):
        raise ValueError(f"options.solver: expected stiffopt.ILQROptions, received "
                         f"{type(o.solver).__name__}")
    from .solver import check_options
    check_options(o.solver)
    try:
        radius = float(o.trust_radius)
    except (TypeError, ValueError):
        radius = float("nan")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"options.trust_radius: expected a finite number > 0 (log-duration "
                         f"units), received {o.trust_radius!r}")
    periods = _periods(options, problem)
    if periods is None:
        raise _per_phase("replan_period", "finite times > 0 s or None", o.replan_period,
                         problem)
    beyond = [j for j, P in enumerate(periods) if P is not None
              and P >= float(plan.durations[j])]
    if beyond and len(beyond) == sum(P is not None for P in periods):
        # longer than every phase it is set for (1e9 ran "0 re-plans"): None says so (one
        # period for all phases may well exceed a short one)
        raise ValueError(f"options.replan_period: expected periods below the planned duration "
                         f"of phase(s) {beyond} ({[float(plan.durations[j]) for j in beyond]} "
                         f"s), received {o.replan_period!r}: no periodic re-plan would run "
                         f"there (None turns them off)")
    if len(plan.u) != problem.num_phases:
        raise ValueError(f"plan: expected {problem.num_phases} phases, received "
                         f"{len(plan.u)}")
    steps_of = _period_steps(options, problem, plan)
    if steps_of is None:
        raise _per_phase("period_steps", "entries P or (P, S) (integer P >= 1 steps, "
                         "S > 0 s) or None", o.period_steps, problem)
    if o.period_budget is not None and (
            np.ndim(o.period_budget) != 1 or len(o.period_budget) != 2
            or not is_integer(o.period_budget[0], 1) or not is_integer(o.period_budget[1], 0)):
        raise ValueError(f"options.period_budget: expected None or (max_iter >= 1, "
                         f"max_outer >= 0), received {o.period_budget}")
    if not 0 < float(o.min_remaining) <= 1:
        raise ValueError(f"options.min_remaining: expected a fraction in (0, 1], received "
                         f"{o.min_remaining}")
    if o.lead is not None and not (np.ndim(o.lead) == 0 or len(o.lead) == problem.num_phases) \
            or not np.all(np.asarray(0.0 if o.lead is None else o.lead, float) >= 0):
        raise _per_phase("lead", "times >= 0 s", o.lead, problem)
    lead_steps = _period_leads(options, problem)
    if lead_steps is None:
        raise _per_phase("period_lead_steps", "integers >= 0", o.period_lead_steps, problem)
    if not isinstance(o.period_pipelined, (bool, np.bool_)):
        raise ValueError(f"options.period_pipelined: expected True or False, received "
                         f"{o.period_pipelined!r}")
    ahead = [j for j, (e, k) in enumerate(zip(steps_of, lead_steps))
             if o.period_pipelined and e is not None and k > e[0]]
    if ahead:
        raise ValueError(f"options.period_lead_steps: expected at most period_steps' P with "
                         f"period_pipelined (a re-plan is due before the plan before it "
                         f"starts otherwise), received {o.period_lead_steps!r} for P "
                         f"{[steps_of[j][0] for j in ahead]} in phases {ahead}")
    if not isinstance(o.replan_before, (tuple, list)) or not all(
            isinstance(e, (tuple, list)) for e in o.replan_before):
        # (0, 0.5) for ((0, 0.5),) failed with "object of type 'int' has no len()"
        raise ValueError(f"options.replan_before: expected a tuple of (phase, seconds, ...) "
                         f"entries, e.g. ((0, 0.5),), received {o.replan_before!r}")
    bad = [e for e in o.replan_before if len(e) not in (2, 3, 4, 5)
           or not is_integer(e[0], 0, problem.num_phases - 1) or not is_number(e[1])
           or not float(e[1]) > 0
           or (len(e) > 2 and e[2] is not None and not is_integer(e[2], 1))
           or (len(e) > 3 and not is_integer(e[3], 1)) or (len(e) > 4 and not is_integer(e[4], 1))]
    if bad:
        raise ValueError(f"options.replan_before: expected (phase in 0.."
                         f"{problem.num_phases - 1}, seconds > 0[, steps >= 1 or None"
                         f"[, max_iter >= 1[, max_outer >= 1]]]) entries, received {bad}")
    short = [e for e in o.replan_before if float(e[1]) <= o.min_remaining *
             float(plan.durations[int(e[0])])]
    if short:
        raise ValueError(f"options.replan_before: expected times left above the "
                         f"min_remaining floor ({o.min_remaining} of the phase's planned "
                         f"duration), received {short}")
    if not (isinstance(o.replan_at_events, (bool, np.bool_)) or (
            isinstance(o.replan_at_events, tuple) and all(
                isinstance(j, (int, np.integer)) and 0 <= j < problem.num_phases
                for j in o.replan_at_events))):
        raise ValueError(f"options.replan_at_events: expected True, False or a tuple of "
                         f"phase indices in 0..{problem.num_phases - 1}, received "
                         f"{o.replan_at_events!r}")
    if o.time_budget_s is not None and not (is_number(o.time_budget_s) and np.isfinite(
            float(o.time_budget_s)) and float(o.time_budget_s) > 0):
        raise ValueError(f"options.time_budget_s: expected None or a finite time > 0 s, "
                         f"received {o.time_budget_s!r}")
    if o.lead_budget is not None and not (is_number(o.lead_budget) and np.isfinite(
            float(o.lead_budget)) and 0 < float(o.lead_budget) <= 1):
        raise ValueError(f"options.lead_budget: expected None or a fraction of the lead "
                         f"in (0, 1], received {o.lead_budget}")
    if o.lead is not None and not np.all(np.isfinite(np.asarray(o.lead, float))):
        raise ValueError(f"options.lead: expected finite times, received {o.lead}")
    if o.delay_clock not in ("wall", "cpu"):
        raise ValueError(f"options.delay_clock: expected 'wall' or 'cpu', received "
                         f"{o.delay_clock!r}")
    if not isinstance(o.final_resolve, (bool, np.bool_)):
        raise ValueError(f"options.final_resolve: expected True or False, received "
                         f"{o.final_resolve!r}")
    if not isinstance(o.hessian_reuse, (int, np.integer)) or isinstance(
            o.hessian_reuse, (bool, np.bool_)) or o.hessian_reuse < 0:
        raise ValueError(f"options.hessian_reuse: expected an integer >= 0, received "
                         f"{o.hessian_reuse!r}")
    if o.temporal_method not in ("quasi-newton", "joint"):
        raise ValueError(f"options.temporal_method: expected 'quasi-newton' or 'joint', "
                         f"received {o.temporal_method!r}")
    if o.reference not in REFERENCES:
        raise ValueError(f"options.reference: expected one of {REFERENCES}, received "
                         f"{o.reference!r}")
    never = [j for j, e in enumerate(steps_of) if e is not None and (
        e[1] < 1 or e[1] * float(plan.durations[j]) / int(plan.u[j].shape[0])
        <= o.min_remaining * float(plan.durations[j]))]
    # P at or beyond the steps of every phase it is set for: no re-plan would be due before
    # a phase's end (25 or 1e6 on a 25-step plan ran "0 re-plans", silently); as for
    # replan_period, one P for all phases may exceed a short one
    long = [j for j, e in enumerate(steps_of) if e is not None and e[0] >= int(plan.u[j].shape[0])]
    if long and len(long) == sum(e is not None for e in steps_of):
        raise ValueError(f"options.period_steps: expected P below the plan's step count of "
                         f"phase(s) {long} ({[int(plan.u[j].shape[0]) for j in long]}), "
                         f"received {o.period_steps!r}: no periodic re-plan would run there")
    if never:
        raise ValueError(f"options.period_steps: expected S above the min_remaining floor "
                         f"({o.min_remaining} of the phase's planned duration) and at least "
                         f"one step of the plan, received {o.period_steps!r}: no periodic "
                         f"re-plan would run in phases {never}")
    return periods, steps_of, lead_steps


def _periods(options, problem):
    """``options.replan_period`` per phase (``None``: no periodic re-plan there), or
    ``None`` where it is malformed."""
    rp, K1 = options.replan_period, problem.num_phases
    per = [rp] * K1 if rp is None or np.ndim(rp) == 0 else list(rp)
    try:
        if len(per) != K1 or not all(p is None or (is_number(p) and np.isfinite(float(p))
                                                   and float(p) > 0) for p in per):
            return None
    except (TypeError, ValueError):
        return None
    return [None if p is None else float(p) for p in per]


def _period_steps(options, problem, plan):
    """``options.period_steps`` per phase as ``(P, K0)`` (``K0``: the most steps a
    re-plan keeps, from ``S`` on the plan's grid) or ``None``; ``None`` where it is
    malformed."""
    ps, K1 = options.period_steps, problem.num_phases
    per = list(ps) if isinstance(ps, (tuple, list)) else [ps] * K1
    if len(per) != K1:
        return None
    out = []
    for j, e in enumerate(per):
        if e is None:
            out.append(None)
            continue
        P, S = tuple(e) if isinstance(e, (tuple, list)) and len(e) == 2 else \
            (None, None) if isinstance(e, (tuple, list)) else (e, None)
        try:
            if P is None or not is_integer(P, 1) or (S is not None and not float(S) > 0):
                return None
        except (TypeError, ValueError):
            return None
        n = int(plan.u[j].shape[0])
        K0 = n if S is None else int(np.floor(float(S) / (float(plan.durations[j]) / n)
                                              + 1e-9))
        out.append((int(P), K0))
    return out

def _period_leads(options, problem):
    """``options.period_lead_steps`` per phase (integers >= 0), ``None`` if invalid."""
    k, K1 = options.period_lead_steps, problem.num_phases
    if k is None:
        return [0] * K1
    per = list(k) if isinstance(k, (tuple, list)) else [k] * K1
    try:
        if len(per) != K1 or any(not is_integer(v, 0) for v in per):
            return None
    except (TypeError, ValueError):
        return None
    return [int(v) for v in per]


def before_steps(e):
    """The step count of a ``replan_before`` entry (``None``: the newest plan's)."""
    return int(e[2]) if len(e) > 2 and e[2] is not None else None


def before_budget(e, o):
    """The ``(max_iter, max_outer)`` of a ``replan_before`` entry (``None``: an event
    re-plan's)."""
    if len(e) < 4:
        return None
    return int(e[3]), int(e[4]) if len(e) > 4 else int(o.max_outer)
