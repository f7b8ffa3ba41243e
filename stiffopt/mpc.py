r"""Event-triggered receding-horizon spatio-temporal control (beyond the paper, its Sect. 7).

A :class:`MPCController` holds a plan, the feedback law of Algorithm 1 on the *remaining*
movement, and re-solves it from the measured state at every switching event (grasp,
touch-down, lift-off) and, optionally, at a fixed rate within a phase. Between re-plans
it applies the current plan's law :math:`u = u_{opt}(t) + L_{opt}(t)(x - x_{opt}(t))`
(eq. 27), through the same ``policy(phase, t_in_phase, x)`` as
:meth:`stiffopt.Solution.policy`, so it runs in :func:`stiffopt.simulate.simulate_events`.

The shortened problem (same compiled code):
    From the measured state :math:`x` at time :math:`t` into phase :math:`j` of a movement
    with phases :math:`0..K`, the remaining movement is the problem of phases
    :math:`j..K` with :math:`x_0 = x`, phase :math:`j`'s duration its remaining planned
    duration (its step count :math:`N_j` kept, so :math:`\Delta t_j` shrinks: a number)
    and the later phases' durations as planned; all of them stay free in Algorithm 1
    (:func:`stiffopt.solve_spatiotemporal`). Only dropping finished phases changes the
    structure: the problem of each suffix :math:`j..K` is built once per controller from
    wrappers that are cached per user callable, so every re-plan of a suffix (and of the
    next cycle of a repeating movement such as hopping, whose next cycle is suffix 0
    again) hits JAX's compilation cache. ``x0`` reaches compiled code as
    ``ProblemData.x0`` (a traced argument); the problem's ``x0`` field takes no part in its
    equality or hash.

    The suffix's parameters are the pair ``(params, offsets)``: ``offsets`` ``(K+1,)`` holds
    the durations of the finished phases and the time already spent in phase ``j``, so that
    a duration cost :math:`c(\tau)` (e.g. the multi-swing's :math:`w_T T_1`, eq. 44) is
    charged on the whole movement's durations, as in the original problem.

Warm start: the current plan shifted to the current time (:func:`shift_plan`): the remaining
controls and gains of the current phase looked up (zero-order hold, as the plan applies
them) at the new, shorter grid's nodes, its states interpolated linearly; later phases as
planned. The first inner iterate is then the *closed-loop* rollout of that law from the
measured state (:func:`closed_loop_controls`), i.e. what the time-indexed feedback law would
do, or the shifted open-loop controls where their rollout costs less (on the multi-swing's
swings, whose controls are mostly saturated, the law's rollout from a state measured
mid-swing cost up to 17400 against the plan's 25: docs/findings.md, session msmpc; both
rollouts in one compiled call, :func:`~stiffopt.shortened.warm_start`); iLQR
only lowers the cost from there, so a re-plan cut short by its budget is never worse, on
the model, than keeping the old law.

Compute budget (:class:`~stiffopt.mpc_options.MPCOptions`): at most ``max_iter`` iLQR iterations per inner solve and
``max_outer`` outer iterations, and optionally ``time_budget_s`` seconds and, for a re-plan
that plans ``lead`` seconds ahead, ``lead_budget`` times its lead (on ``delay_clock``'s clock).
A time limit is polled within the inner solves too (every
:data:`~stiffopt.temporal.inner.INTERRUPT_CHUNK` iterations of a re-plan with a timing step,
every iteration of a fixed-time one; ``solve_spatiotemporal(should_stop=...)``), so a re-plan
overruns it by what no poll can stop: the warm start's rollouts, the chunk in progress, one
outer derivative evaluation and the final gains (on the multi-swing the median re-plans
overran their limits by up to 35 ms: docs/findings.md, session 17). When the budget ends,
the best iterate so far is used (iLQR and the outer loop keep only cost decreases) and the re-plan's record
says ``budget_exhausted``. Why a bound tied to the lead: a delayed plan that takes longer
than its lead starts after the instant it was planned for, from a state it did not plan
from; on the multi-swing those late re-plans caught all three bars in 15 of 67 runs against
24 of 33 on time (docs/findings.md, session 16).

Compute delay (``apply_delay``): each new plan is applied only once the simulated clock has
advanced by the re-plan's measured compute time; until then the previous plan runs. Re-plans
queue: one requested while another is still "computing" starts when that one ends. The
clock is the sum of the phases' elapsed times as seen by the policy; an event is located by
the simulator, but the controller sees it at its next sample, so the clock may lag by less
than one control period per event.

Horizon of a repeating movement (``horizon_cycles``, hopping): with one cycle, a re-plan at
touch-down has only the stance left and its periodicity cost due at the planned end of the
stance, while the real lift-off is the event ``r = r0``: after a push the re-planned stance
lifted off 25 ms early in a state far from the orbit, and the MPC lost pushes that the
time-indexed law recovers (docs/findings.md). With ``horizon_cycles = 2`` every re-plan
also plans the next cycle (the wrap transition between them carries the lift-off map and
a via-point cost that puts the planned lift-off where the real one happens), so the
periodicity cost is due one cycle later and the first lift-off need not be perfect. The
price is a problem twice as long: on the hopper a re-plan took a median 160 ms against 26 ms
for one cycle (``benchmarks/mpc_replan.py --quick``, loaded 2-core CPU). ``tail_steps``
plans the cycles after the current one on fewer steps (the tail only shapes where the
current cycle ends; it is re-planned on the full grid when its cycle comes, warm-started
with the tail re-sampled: :func:`~stiffopt.shortened.regrid`). ``lookahead_steps`` does the
same within one movement (``horizon_cycles = 1``): the phases after the one a re-plan starts
in are planned on fewer steps (they only shape how the current phase ends) and re-planned on
their own grid at their event; until that re-plan is applied (a delayed one), the robot runs
the look-ahead's law.

Model error (``estimator``, :mod:`stiffopt.estimation`): every re-plan plans with the
controller's ``params``; with an estimator those are re-fitted to the measured motion
before each re-plan (the fit's time counts in the re-plan's), so that a robot whose masses
differ from the model's is planned for as it is, not as the model says (adaptive MPC).

Why these choices: re-planning at events is where a time-indexed law loses its phase (a
touch-down early or late, a grasp at a different instant); within a long phase (the 5 s
multi-swing pumping) a fixed rate lets the plan re-time the rest before the error has grown.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, List, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .hybrid import HybridProblem, Transition, normalize_params
from .ilqr import Status
from .mpc_options import MPCOptions, Replan, before_budget, before_steps, resolve
from .shortened import (closed_loop_controls, interp_states, regrid, repeated_problem,
                        replan_summary, sampled_law, shift_plan, step_counts,
                        suffix_problem, warm_start, with_x0)
from .driver import EachStep
from .solution import (Solution, check_grid, check_plan_finite, check_policy_arguments,
                       check_start)


@dataclass
class _Plan:
    sol: Solution     # a solution of suffix ``j0`` (or of the whole problem)
    j0: int           # global index of its first phase
    cycle: int
    t0: float         # time into phase j0 at which it starts
    ready: float = 0.0    # clock at which it may be applied
    record: Optional[Replan] = None


# ---------------------------------------------------------------------- the controller
class _TimeUp(KeyboardInterrupt):
    """Raised from a fixed-time re-plan's per-iteration hook when the time limit is spent
    (the solver ends as on Ctrl-C, with the best iterate so far; a re-plan with a timing
    step polls the limit through ``solve_spatiotemporal(should_stop=...)``)."""


@dataclass
class MPCController:
    """Receding-horizon spatio-temporal controller around a plan of ``problem``.

    Args:
        problem: the whole movement (phases ``0..K``).
        plan: its :class:`~stiffopt.Solution` (Algorithm 1's output), the first plan and
            the law of every new cycle until that cycle's first re-plan is applied.
        options: :class:`MPCOptions`.
        cyclic: the movement repeats (hopping): after phase ``K`` comes phase 0 of the next
            cycle (the simulator's phase index wraps around).
        params: the parameters the controller plans with (default ``problem.params``: the
            nominal model, whatever the simulated robot is).
        horizon_cycles: a repeating movement (``cyclic``) is planned this many cycles ahead:
            a re-plan in phase ``j`` solves phases ``j..K`` of this cycle and all phases of
            the next ``horizon_cycles - 1`` (:func:`~stiffopt.shortened.repeated_problem`),
            warm-started with the periodic plan for the cycles the previous plan did not
            reach; the part of a plan past this cycle is the law of the next cycle until
            that cycle's first re-plan is applied.
        wrap: the :class:`~stiffopt.Transition` from phase ``K`` to phase 0 of the next cycle
            (its reset and via-point cost), needed when ``horizon_cycles > 1``.
        tail_steps: with ``horizon_cycles > 1``, the step counts of the phases of the cycles
            after the current one, one per phase (``None``: the problem's): a coarser tail
            of the horizon, re-sampled onto the problem's grid when its cycle comes.
        lookahead_steps: with ``horizon_cycles == 1``, the step counts of the phases after
            the one a re-plan starts in, one entry per phase (``None`` entries and
            ``None``: the problem's): a coarser look-ahead (the multi-swing's swings 2 and
            3 while the swing-up is re-planned), re-sampled onto the problem's grid when
            its phase comes.
        estimator: a :class:`~stiffopt.estimation.ParameterEstimator` (adaptive MPC): the
            controller records every sample into it and each re-plan plans with its
            estimate of ``params`` (``None``: ``params`` throughout). The estimate's time
            counts in the re-plan's compute time (and so in its delay).

    ``policy(phase, t_in_phase, x)`` is the control; ``replans`` the records;
    :meth:`timing` the compute-time summary.
    """

    problem: HybridProblem
    plan: Solution
    options: MPCOptions = MPCOptions()
    cyclic: bool = False
    params: Any = None
    horizon_cycles: int = 1
    wrap: Optional[Transition] = None
    tail_steps: Optional[tuple] = None
    lookahead_steps: Optional[tuple] = None
    estimator: Any = None
    replans: List[Replan] = field(default_factory=list)

    def __post_init__(self):
        check_grid(self.plan, self.problem, "plan")
        check_plan_finite(self.plan, "plan")
        check_start(self.plan, self.problem, self.plan.params, "plan")
        self._deadline_costs = {}
        self._period_of, self._steps_of, self._lead_steps = resolve(self.options,
                                                                     self.problem, self.plan)
        self.params = self.problem.params if self.params is None else self.params
        if self.estimator is not None:
            # strongly typed leaves, as the estimates' are: the re-plans' programs are
            # compiled once for both (a weakly typed Python float would recompile them)
            self.params = jax.tree_util.tree_map(
                lambda a: jnp.asarray(a, dtype=jnp.asarray(a).dtype), self.params)
        else:
            # on the device once, as every solve would put them there: each re-plan
            # transferred the multi-swing's 32 Python floats three times, 1.3 ms each
            # (session 30)
            self.params = normalize_params(self.params)
        self._nominal = self.params
        if not isinstance(self.horizon_cycles, (int, np.integer)) or self.horizon_cycles < 1 \
                or (self.horizon_cycles > 1 and not self.cyclic):
            raise ValueError(f"horizon_cycles: expected an integer >= 1 (> 1 only with "
                             f"cyclic=True), received {self.horizon_cycles!r} (cyclic="
                             f"{self.cyclic})")
        if self.tail_steps is not None and self.horizon_cycles == 1:
            raise ValueError(f"tail_steps: expected None with horizon_cycles 1, received "
                             f"{self.tail_steps!r}")
        if self.lookahead_steps is not None:
            if self.horizon_cycles > 1:
                raise ValueError(f"lookahead_steps: expected None with horizon_cycles > 1 "
                                 f"(tail_steps coarsens the later cycles), received "
                                 f"{self.lookahead_steps!r}")
            self.lookahead_steps = step_counts("lookahead_steps", self.lookahead_steps,
                                               self.problem.num_phases, allow_none=True)
        self._planning = self.problem if self.horizon_cycles == 1 else \
            repeated_problem(self.problem, self.wrap, self.horizon_cycles, self.tail_steps)
        self._suffix = {}
        self._warming = False     # in warmup(): no time limit fires
        self._lo, self._hi = self.problem.bounds()
        self.reset()

    def reset(self, records: bool = False):
        """Back to the start of the movement with the original plan. The re-plan records
        (``replans``, which :meth:`timing` and :attr:`status` summarize) are kept across
        runs unless ``records`` (a new user pooled the timings of three scenarios
        unawares)."""
        if records:
            self.replans.clear()
        self._active = _Plan(self.plan, 0, 0, 0.0)
        self._pending: List[_Plan] = []
        self._phase, self._cycle, self._t_last = None, 0, 0.0
        self._phase_start = 0.0   # clock at the start of the current phase
        self._last_replan = 0.0   # time into the current phase of the last re-plan
        self._busy_until = 0.0
        self._fired = set()       # the entries of options.replan_before done in this phase
        self._hessians = {}       # suffix -> [outer Hessian, re-plans left to reuse it]
        self._due_steps = None
        self._due_budget = None
        self._durations_seen: List[float] = []
        if self.estimator is not None:
            self.estimator.reset()
            self.params = self._nominal

    # ------------------------------------------------------------------ planning
    def suffix(self, j: int, steps=None) -> HybridProblem:
        """The shortened problem from phase ``j`` (on ``steps`` steps where given)."""
        if steps == self._planning.phases[j].num_steps:
            steps = None
        if (j, steps) not in self._suffix:
            self._suffix[(j, steps)] = suffix_problem(self._planning, j, steps,
                                                      self.lookahead_steps)
        return self._suffix[(j, steps)]

    def _local(self, pl: _Plan, j: int):
        """Where plan ``pl`` holds phase ``j`` of the current cycle: ``(local phase, time
        offset of its local time in phase j)``, or ``None``."""
        K1 = self.problem.num_phases
        if pl.cycle == self._cycle and pl.j0 <= j:
            lj = j - pl.j0
        elif pl.cycle < self._cycle:
            lj = (K1 - pl.j0) + (self._cycle - pl.cycle - 1) * K1 + j
        else:
            return None
        if lj >= len(pl.sol.u):
            return None
        return lj, (pl.t0 if lj == 0 else 0.0)

    def _source(self, j: int):
        """The newest plan that covers phase ``j`` of the current cycle: ``(plan, local
        phase, time offset of its local time in phase j)``."""
        for pl in reversed([self._active] + self._pending):
            where = self._local(pl, j)
            if where is not None:
                return (pl,) + where
        return _Plan(self.plan, 0, self._cycle, 0.0), j, 0.0

    def _extend(self, us, xs, Ls, d, j, need):
        """The shifted plan continued with the periodic plan's cycles up to ``need``
        phases (a horizon past the end of the previous plan)."""
        us, xs, Ls, d = list(us), list(xs), list(Ls), list(d)
        K1, p = self.problem.num_phases, self.plan
        while len(us) < need:
            k = (j + len(us)) % K1      # its phase index within its cycle
            us.append(np.asarray(p.u[k]))
            xs.append(np.asarray(p.x[k]))
            Ls.append(np.asarray(p.gains[k]))
            d.append(float(p.durations[k]))
        return tuple(us), tuple(xs), tuple(Ls), np.asarray(d, dtype=float)

    def _warm(self, j: int, t: float, x, steps=None):
        """The shortened problem from ``x`` at ``t`` into phase ``j`` (its remaining part on
        ``steps`` steps, default the newest plan's), its data and the shifted plan:
        ``(problem, data, (us, xs, Ls), durations, params)``."""
        src, lj, off = self._source(j)
        t_local = t - off
        remaining = max(float(src.sol.durations[lj]) - t_local, self._floor(j))
        if steps is None:
            steps = self._grid(src, lj, j)
        us, xs, Ls, d = shift_plan(src.sol, lj, max(t_local, 0.0), remaining, int(steps))
        sp = self.suffix(j, int(steps))
        us, xs, Ls, d = self._extend(us, xs, Ls, d, j, sp.num_phases)
        # every phase on the suffix's grid (a coarse tail becomes the current cycle, the
        # periodic plan's phases become the tail)
        us, xs, Ls = (tuple(p) for p in zip(*(regrid(u, xx, L, ph.num_steps)
                                             for u, xx, L, ph in zip(us, xs, Ls, sp.phases))))
        done = np.zeros(self._planning.num_phases)
        done[:j] = self._done_durations(j)
        done[j] = t
        params = (self.params, jnp.asarray(done))
        sp = with_x0(sp, x)
        return sp, sp.data(durations=d, params=params), (us, xs, Ls), d, params

    def _grid(self, src: _Plan, lj: int, j: int) -> int:
        """The step count a re-plan of phase ``j`` starts from: the newest plan's grid where
        it planned phase ``j`` as its first phase (``lj == 0``), the problem's where it
        holds phase ``j`` later (its look-ahead or its next cycles' tail, on
        ``lookahead_steps`` / ``tail_steps``: a phase is re-planned on its own grid when
        it comes)."""
        return int(src.sol.u[lj].shape[0]) if lj == 0 else self._planning.phases[j].num_steps

    def _predict(self, j: int, t: float, x, lead: float, steps=None):
        """The state ``lead`` seconds after ``t`` into phase ``j``: the newest plan's law
        run on the model from ``x`` (eq. 27, the shortened problem's grid, its states
        interpolated linearly). ``None`` when less than the ``min_remaining`` floor would be
        left of the phase then (the plan's end stretched to the floor: on the multi-swing
        a 0.2 s rest of the swing-up planned over 0.59 s cost 581736 on the model)."""
        sp, data, law, d, _ = self._warm(j, t, x, steps)
        if lead >= float(d[0]) - self._floor(j):    # the plan would start in the floor zone
            return None
        _, _, X = closed_loop_controls(sp, data, *law, states=True)
        grid = np.linspace(0.0, float(d[0]), X[0].shape[0])
        return interp_states(lead, grid, np.asarray(X[0]))

    def replan(self, j: int, t: float, x, steps=None, periodic: bool = False,
               budget=None) -> Replan:
        """Re-solve the remaining movement from state ``x`` at ``t`` into phase ``j`` (with
        ``options.lead``: from the state predicted ``lead`` seconds later; the rest of
        phase ``j`` on ``steps`` steps where given, default the newest plan's; ``periodic``:
        with ``options.period_budget``; ``budget``: ``(max_iter, max_outer)`` instead)."""
        o = self.options
        K1 = self.problem.num_phases
        if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < K1:
            raise ValueError(f"j: expected a phase index in 0..{K1 - 1}, received {j!r}")
        if not (np.isfinite(t) and t >= 0):
            raise ValueError(f"t: expected a finite time >= 0 s into phase {j}, received {t!r}")
        if np.shape(x) != (self.problem.state_dim,):
            raise ValueError(f"x: expected shape ({self.problem.state_dim},), received "
                             f"{np.shape(x)}")
        if not np.all(np.isfinite(np.asarray(x, dtype=float))):
            raise ValueError(f"x: expected a finite state to re-plan from, received "
                             f"{np.asarray(x).tolist()}")
        max_iter, max_outer = budget if budget is not None else o.period_budget \
            if periodic and o.period_budget is not None else (o.max_iter, o.max_outer)
        t0, c0 = time.perf_counter(), time.process_time()
        if self.estimator is not None:
            self.params = self.estimator.update(self._nominal)
        clock = self._phase_start + t
        lead, k = self._lead(j, t, steps, periodic)
        x_hat = self._predict(j, t, x, lead, steps) if lead > 0 else None
        diverged = x_hat is not None and not np.all(np.isfinite(x_hat))
        if x_hat is None or diverged:
            lead = 0.0      # from the measured state (a diverging prediction says so)
        else:
            x, t = x_hat, t + lead
            if k > 0:       # the kept grid's steps after the lead
                steps = steps - k
        sp, data, law, d, params = self._warm(j, t, x, steps)
        # the closed-loop law's controls, or the open-loop shift where that law diverges
        # (NaN) or does worse
        u_warm, warm_cost = warm_start(sp, data, *law)
        # hessian_reuse: a timing re-plan's matrix, kept per suffix j (its outer
        # variables, whatever its step count)
        shares = bool(o.hessian_reuse) and int(max_outer) > 0 \
            and o.temporal_method == "quasi-newton"
        kept = self._hessians.get(j) if shares else None
        reuse = kept is not None and kept[1] > 0
        over = self._deadline((j, steps, int(max_iter), int(max_outer), reuse), lead, t0, c0)
        sol = self._solve(sp, u_warm, d, params, int(max_iter), int(max_outer), over,
                          kept[0] if reuse else None)
        compute, cpu = time.perf_counter() - t0, time.process_time() - c0
        timed_out = over.fired
        if sol.status == Status.INTERRUPTED and not timed_out:
            raise KeyboardInterrupt
        exhausted = sol.status == Status.MAX_ITERATIONS or timed_out or \
            sol.info.get("inner_status") == Status.MAX_ITERATIONS.name
        rec = Replan(clock, j, self._cycle, t - lead, compute, sol.status, bool(exhausted),
                     sol.cost, warm_cost, lead=lead, cpu_s=cpu, periodic=periodic,
                     timed_out=bool(timed_out), hessian_reused=bool(reuse),
                     prediction_failed=bool(diverged))
        if shares:
            H = sol.info.get("outer_hessian")
            if H is None:
                self._hessians.pop(j, None)     # none to pass on: the next one computes it
            else:
                self._hessians[j] = [H, kept[1] - 1 if reuse else int(o.hessian_reuse)]
        self.replans.append(rec)
        if o.delay_clock == "cpu":
            compute = cpu
        if sol.status != Status.NON_FINITE:
            start = max(clock, self._busy_until) if o.apply_delay else clock
            ready = max(start + compute, clock + lead) if o.apply_delay else clock + lead
            self._busy_until = start + compute if o.apply_delay else clock
            self._pending.append(_Plan(sol, j, self._cycle, t, ready, rec))
        return rec

    def _lead(self, j, t, steps, periodic):
        """``(lead [s], k)``: how far ahead of ``t`` into phase ``j`` a re-plan plans from
        (``options.lead``), and ``k`` the steps of the kept grid that lead spans for a
        periodic re-plan on ``period_steps`` (``period_lead_steps``; 0 otherwise)."""
        o = self.options
        # a periodic re-plan on period_steps keeps the plan's grid: no lead in seconds,
        # which would shift it by a fraction of a step
        aligned = periodic and self._steps_of[j] is not None
        lead = 0.0 if o.lead is None or aligned else float(np.broadcast_to(
            np.asarray(o.lead, float), (self.problem.num_phases,))[j])
        k = self._lead_steps[j] if aligned and steps is not None else 0
        if k > 0:       # a lead of k steps of the kept grid, leaving more than the floor
            dt = max(self._left(j, t), self._floor(j)) / steps
            if (steps - k) * dt > self._floor(j):
                lead = k * dt
        return lead, k

    def _deadline(self, key, lead, t0, c0):
        """The re-plan's time limit (:class:`~stiffopt.temporal.inner.Deadline`) on the clock
        the delay is measured with, started at ``t0`` (wall) / ``c0`` (CPU): the least of
        ``time_budget_s`` and ``lead_budget`` times the lead; none while warming up (every
        piece compiles then, the polled inner solve included). It keeps the least measured
        times of the outer derivatives per ``key`` (the shortened problem and the budget),
        so that the solve skips one that would cross the limit."""
        from .temporal.inner import Deadline
        o = self.options
        now = time.process_time if o.delay_clock == "cpu" else time.perf_counter
        limits = [b for b in (o.time_budget_s, None if o.lead_budget is None or lead <= 0
                              else o.lead_budget * lead) if b is not None]
        costs = self._deadline_costs.setdefault(key, {})
        return Deadline(now, None if not limits or self._warming else
                        (c0 if o.delay_clock == "cpu" else t0) + min(limits), costs)

    def _solve(self, sp, u_warm, d, params, max_iter, max_outer, over, hessian):
        """One re-plan's solve within its budget: fixed durations (``max_outer == 0``, the
        limit ``over`` polled every iteration) or Algorithm 1 with ``max_outer`` timing
        steps (``over`` polled by the solver), its quasi-Newton matrix started from
        ``hessian`` where given."""
        from .solver import solve
        from .temporal import TemporalOptions, solve_spatiotemporal
        o = self.options
        inner = o.solver._replace(max_iter=max_iter)
        if max_outer == 0:
            def hook(_):
                if over():
                    raise _TimeUp
            return solve(sp, list(u_warm), options=inner, durations=d, params=params,
                         callbacks=(EachStep(hook),))
        reach = None
        if o.temporal_method == "joint":    # as far as max_outer trust-region steps
            r = np.exp(float(o.trust_radius) * max_outer)
            reach = (np.asarray(d, float) / r, np.asarray(d, float) * r)
        temporal = TemporalOptions(method=o.temporal_method, trust_radius=o.trust_radius,
                                   tol=1e-5, max_outer=max_outer, duration_bounds=reach,
                                   gradient_at_cap=False, initial_hessian=hessian,
                                   final_resolve=bool(o.final_resolve))
        timed = o.time_budget_s is not None or o.lead_budget is not None
        # no progress bar: a re-plan is one step of the controller (a study of hundreds of
        # re-plans drew one bar each on stderr)
        return solve_spatiotemporal(sp, list(u_warm), temporal=temporal, durations=d,
                                    params=params, options=inner, progress=False,
                                    should_stop=over if timed else None)

    def _floor(self, j):
        """The shortest horizon of phase ``j`` a re-plan gets [s] (``min_remaining`` of its
        planned duration)."""
        return self.options.min_remaining * float(self.plan.durations[j])

    def _left(self, j, t):
        """Planned time left in phase ``j`` at ``t`` into it [s] (negative: running late)."""
        src, lj, off = self._source(j)
        return off + float(src.sol.durations[lj]) - t

    def _done_durations(self, j):
        """Durations of the finished phases of this cycle (as seen; the plan's for those the
        controller did not see, e.g. a re-plan called directly: not the problem's initial
        guesses, which would charge the duration cost on the wrong total; the ones seen are
        kept where only some were)."""
        seen = [float(d) for d in self._durations_seen[:j]]
        return np.asarray(seen + [float(d) for d in self.plan.durations[len(seen):j]])

    # ------------------------------------------------------------------ the law
    def policy(self, phase: int, t_in_phase: float, x) -> np.ndarray:
        """The control at ``t_in_phase`` into ``phase`` (as :meth:`Solution.policy`),
        re-planning when a phase starts, at the fixed rate and at ``replan_before``;
        clipped to the bounds."""
        o = self.options
        # refused before anything is changed: a rejected call leaves the controller as it was
        x = check_policy_arguments(phase, t_in_phase, x, self.problem.num_phases,
                                   self.problem.state_dim)
        event = self._phase is not None and (phase != self._phase
                                             or t_in_phase < self._t_last - 1e-12)
        if event:
            self._check_event(phase, t_in_phase)
        if self._phase is None:
            self._phase = phase
        elif event:
            self._phase_start += self._t_last
            self._durations_seen.append(self._t_last)
            if phase <= self._phase:                    # wrapped around: the next cycle
                self._cycle += 1
                self._durations_seen = []
            self._phase, self._last_replan, self._fired = phase, 0.0, set()
            ev = o.replan_at_events         # a bool or a tuple of phases (checked)
            if (phase in ev) if isinstance(ev, tuple) else ev:
                self.replan(phase, t_in_phase, x)
        elif self._period_of[phase] is not None and \
                t_in_phase - self._last_replan >= self._period_of[phase] - 1e-9:
            self._last_replan = t_in_phase
            if not 0 < self._left(phase, t_in_phase) < self._floor(phase):
                self.replan(phase, t_in_phase, x, periodic=True)
        elif self._steps_due(phase, t_in_phase):
            self.replan(phase, t_in_phase, x, self._due_steps, periodic=True)
        elif self._due_before(phase, t_in_phase):
            self.replan(phase, t_in_phase, x, self._due_steps, budget=self._due_budget)
        self._t_last = t_in_phase
        clock = self._phase_start + t_in_phase
        ready = [i for i, pl in enumerate(self._pending) if pl.ready <= clock + 1e-12]
        if ready:
            # the newest ready plan supersedes every plan queued before it, ready or not (a
            # plan with a lead can be due after a newer one without); a plan of a finished
            # horizon is dropped
            done, self._pending = self._pending[:ready[-1] + 1], self._pending[ready[-1] + 1:]
            pl = next((p for p in reversed(done) if self._local(p, phase) is not None), None)
            if pl is not None:
                self._active = pl
                pl.record.applied_at = clock
        pl, lj, off = self._law(phase)
        # a plan whose start lies ahead (planned from a predicted state) applies its first
        # step until then, as the law before a phase's start always did
        t_plan = max(t_in_phase - off, 0.0)
        u = np.clip(pl.sol.policy(lj, t_plan, x, reference=o.reference), self._lo, self._hi)
        if self.estimator is not None:
            self.estimator.record(phase, t_in_phase, x, u)
        return u

    def _check_event(self, phase: int, t: float):
        """Refuse (before anything changes) a phase change the movement cannot make: the
        next phase only, phase 0 after the last one where the movement repeats (a skipped
        phase was taken, and its duration charged as the plan's); a time going back within
        a phase is no event."""
        K = self.problem.num_phases - 1
        if phase == self._phase + 1:
            return
        if phase == 0 and self._phase == K and self.cyclic:
            return
        if phase == self._phase:
            raise ValueError(f"t_in_phase: went back from {self._t_last!r} to {t!r} within "
                             f"phase {phase} (a new run of the movement starts with reset())")
        raise ValueError(f"phase: expected phases in order, received {phase} after "
                         f"{self._phase} (the next is {self._phase + 1 if self._phase < K else 0}"
                         + ("" if self.cyclic or self._phase < K else
                            ": a repeating movement needs cyclic=True")
                         + "; a new run of the movement starts with reset())")

    def _due_before(self, j, t):
        """A re-plan of ``options.replan_before`` is due at ``t`` into phase ``j`` (each
        entry once per phase; entries passed together give one re-plan)."""
        due = {e for e in self.options.replan_before if int(e[0]) == j and e not in self._fired
               and self._left(j, t) <= float(e[1])}
        self._fired |= due
        if due:
            last = min(due, key=lambda e: float(e[1]))
            self._due_steps = before_steps(last)
            self._due_budget = before_budget(last, self.options)
        return bool(due)

    def _steps_due(self, j, t):
        """A re-plan of ``options.period_steps`` is due at ``t`` into phase ``j``: ``P`` steps
        of the newest plan's phase have passed since it starts (since its request with
        ``options.period_pipelined``: :meth:`_ahead`); it keeps the steps left
        (``self._due_steps``), once each, and none within the ``min_remaining`` floor."""
        if self._steps_of[j] is None:
            return False
        P, K0 = self._steps_of[j]
        src, lj, off = self._source(j)
        n = self._grid(src, lj, j)
        keep, dt = min(n - P + self._ahead(src, lj, j), K0), float(src.sol.durations[lj]) / n
        if keep < 1 or keep * dt <= self._floor(j) or ("steps", keep) in self._fired \
                or self._left(j, t) > keep * dt + 1e-9:
            return False
        self._fired.add(("steps", keep))
        self._due_steps = keep
        return True

    def _ahead(self, src: _Plan, lj: int, j: int) -> int:
        """The steps of phase ``j`` between the request of plan ``src`` and its start where
        the next re-plan of ``period_steps`` counts from the request
        (``options.period_pipelined``, a kept-grid re-plan with its lead); 0 otherwise."""
        rec = src.record
        aligned = rec is not None and rec.periodic and rec.lead > 0 and lj == 0
        return self._lead_steps[j] if self.options.period_pipelined and aligned else 0

    def _law(self, j):
        where = self._local(self._active, j)
        if where is not None:
            return (self._active,) + where
        return _Plan(self.plan, 0, self._cycle, 0.0), j, 0.0

    def phase_end(self, j: int) -> float:
        """The current plan's end of phase ``j``, in the phase's own time [s] (where a
        simulation without a guard ends the phase)."""
        pl, lj, off = self._law(j)
        return off + float(pl.sol.durations[lj])

    def warmup(self):
        """Compile every suffix's re-plan once (a re-plan from the plan's own state at the
        start of each phase), then forget those records and start over: the timings of
        :meth:`timing` are then those of compiled code."""
        self._warming = True
        try:
            self._warmup()
        finally:
            self._warming = False

    def _warmup(self):
        n_rec, o = len(self.replans), self.options
        fixed = o.period_budget is not None and int(o.period_budget[1]) == 0
        for j in range(self.problem.num_phases):
            self.replan(j, 0.0, self.plan.x[j][0])
            if fixed and self._period_of[j] is not None:     # the fixed-time re-plan's code
                self.replan(j, 0.0, self.plan.x[j][0], periodic=True)
        for e in o.replan_before:
            if before_steps(e) is not None:
                j = int(e[0])
                t = max(float(self.plan.durations[j]) - float(e[1]), 0.0)
                x = self._plan_state(j, t)
                self.replan(j, t, x, before_steps(e), budget=before_budget(e, o))
                if fixed and self._period_of[j] is not None:
                    self.replan(j, t, x, before_steps(e), periodic=True)
        for j, e in enumerate(self._steps_of):       # each step count of period_steps
            if e is None:
                continue
            (P, K0), T = e, float(self.plan.durations[j])
            n = int(self.plan.u[j].shape[0])
            keep = min(n - P, K0)
            while keep >= 1 and keep * T / n > self._floor(j):
                t = T * (n - keep) / n
                self.replan(j, t, self._plan_state(j, t), keep, periodic=True)
                # the next one is due P steps into this one's plan (after its lead), or P
                # steps after this one's request (period_pipelined)
                led = self.replans[-1].lead > 0 and not o.period_pipelined
                keep -= P + (self._lead_steps[j] if led else 0)
        if self.estimator is not None:
            self.estimator.warmup(self._nominal)
        del self.replans[n_rec:]
        self.reset()

    def _plan_state(self, j, t):
        """The plan's state ``t`` into phase ``j`` (linear between its nodes)."""
        p = self.plan
        tj = p.t[j] - p.t[j][0]
        return interp_states(t, tj, np.asarray(p.x[j]))

    # ------------------------------------------------------------------ reporting
    def timing(self) -> dict:
        """Compute times of the re-plans [ms] since the controller was built (or since
        ``reset(records=True)``): ``{"count", "median", "p95", "max",
        "budget_exhausted", "cpu_median", "cpu_p95", "cpu_max"}`` (``budget_exhausted``:
        the fraction of re-plans cut by the budget; ``cpu_*``: the process's CPU time;
        :func:`~stiffopt.shortened.replan_summary`)."""
        return replan_summary(self.replans)

    @property
    def status(self) -> str:
        """A readable state of the controller: re-plans so far and how many the budget cut."""
        s = self.timing()
        if not s["count"]:
            return "0 re-plans"
        failed = sum(r.status == Status.NON_FINITE for r in self.replans)
        return (f"{s['count']} re-plans, {100 * s['budget_exhausted']:.0f} % ended by the "
                f"compute budget (best iterate used), median {s['median']:.1f} ms"
                + (f", {failed} NON_FINITE (not applied: the previous plan kept)"
                   if failed else ""))


__all__ = ["MPCController", "MPCOptions", "Replan", "sampled_law", "suffix_problem", "repeated_problem",
           "shift_plan", "closed_loop_controls", "replan_summary"]
