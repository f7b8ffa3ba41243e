"""Fixed-time solve of a hybrid problem: iLQR with jumps (Algorithm 1, lines 4-6).

:func:`solve` validates the initial guess, runs the compiled
:func:`stiffopt.ilqr.ilqr_step`, up to :data:`CHUNK` iterations per compiled call
(:func:`jit_chunk`), through :func:`stiffopt.driver.drive` (iteration table with
``verbose``, a clean stop on Ctrl-C with the best iterate so far) and returns a
:class:`~stiffopt.Solution` whose feedback gains are recomputed at the final trajectory
(:func:`finish`).
"""
from __future__ import annotations

import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .driver import History, IterationTable, PackedSummary, chunk_loop, drive
from .hybrid import HybridProblem, ProblemData, check_data, time_grids
from .checks import invalid, is_integer, require_float64
from .ilqr import (SCALE_FLOOR, ILQROptions, ILQRState, converged_to,
                   ilqr_init, ilqr_loop, ilqr_step, jit_cost_breakdown, jit_init)
from .phases import max_gap
from .shooting import gap_report, initial_states, jit_init_guess
from .solution import Solution
from .status import MESSAGES, Status


def initial_controls(problem: HybridProblem, u_init=None) -> tuple:
    """Per-phase ``(N_j, m)`` controls from ``u_init``.

    ``u_init`` may be ``None`` (zeros, clipped into the bounds), an ``(m,)`` constant, an
    ``(sum N_j, m)`` array, or a sequence of per-phase ``(N_j, m)`` arrays.
    """
    m, Ns = problem.control_dim, problem.num_steps
    lo, hi = problem.bounds()
    if u_init is None:
        u0 = np.clip(np.zeros(m), lo, hi)
        return tuple(jnp.tile(u0, (N, 1)) for N in Ns)
    if isinstance(u_init, (list, tuple)) and len(u_init) == len(Ns) and all(
            np.ndim(a) == 2 for a in u_init):
        out = []
        for j, (a, N) in enumerate(zip(u_init, Ns)):
            a = np.asarray(a, dtype=float)
            if a.shape != (N, m):
                raise ValueError(f"u_init[{j}]: expected shape ({N}, {m}), received {a.shape}")
            out.append(a)
    else:
        a = np.asarray(u_init, dtype=float)
        if a.shape == (m,):
            out = [np.tile(a, (N, 1)) for N in Ns]
        elif a.shape == (sum(Ns), m):
            out = np.split(a, np.cumsum(Ns)[:-1])
        else:
            raise ValueError(f"u_init: expected shape ({m},), ({sum(Ns)}, {m}) or one "
                             f"(N_j, {m}) array per phase, received {a.shape}")
    for j, a in enumerate(out):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"u_init: expected finite values, received non-finite in phase {j}")
    return tuple(jnp.asarray(a) for a in out)


def check_options(options: Optional[ILQROptions]) -> ILQROptions:
    """``options`` (default :class:`~stiffopt.ILQROptions`), checked before tracing.

    Raises:
        ValueError: naming the option, the expected and the received value
            (:func:`stiffopt.checks.invalid`).
    """
    require_float64()
    options = ILQROptions() if options is None else options
    if not isinstance(options, ILQROptions):
        raise invalid("options", "stiffopt.ILQROptions", type(options).__name__)
    for nm in ("max_iter", "stall_iter"):
        if not is_integer(getattr(options, nm), 1):
            raise invalid(f"options.{nm}", "an integer >= 1", getattr(options, nm))
    for nm in ("tol", "mu_min", "mu_max", "mu_factor", "c1", "min_alpha"):
        v = float(getattr(options, nm))
        if not np.isfinite(v) or v <= 0:
            raise invalid(f"options.{nm}", "a finite number > 0", v)
    if float(options.mu_factor) <= 1:
        raise invalid("options.mu_factor", "> 1", options.mu_factor)
    if not 0 <= float(options.reg_alpha) <= 1:
        raise invalid("options.reg_alpha", "a number in [0, 1]", options.reg_alpha)
    for nm in ("mu_init", "reg_control", "reg_state", "early_tol", "stall_tol",
               "stall_stationary", "gains_mu"):
        v = float(getattr(options, nm))
        if not np.isfinite(v) or v < 0:
            raise invalid(f"options.{nm}", "a finite number >= 0", v)
    if float(options.reg_control) == 0 and float(options.reg_state) == 0:
        raise invalid("options.reg_control / reg_state", "at least one > 0",
                      (options.reg_control, options.reg_state))
    if np.isnan(float(options.early_below)):
        raise invalid("options.early_below", "a number (not NaN)", options.early_below)
    if float(options.mu_min) > float(options.mu_max):
        raise invalid("options.mu_min", f"<= mu_max ({options.mu_max})", options.mu_min)
    if float(options.c1) >= 1:
        # c1 >= 1 asks a step to lower J by more than its model predicts: no step of a
        # quadratic passes (LINE_SEARCH_FAILED on an LQ problem, blaming the problem)
        raise invalid("options.c1", "a sufficient-decrease ratio in (0, 1)", options.c1)
    if float(options.min_alpha) > 1:
        raise invalid("options.min_alpha", "a step fraction in (0, 1]", options.min_alpha)
    return options


def traced_options(options: ILQROptions) -> ILQROptions:
    """Options as arrays, so that changing them never recompiles (strongly typed, so that
    options derived from them inside the outer loop share their signature). The arrays of
    options of plain numbers are kept (:data:`_TRACED`, by value and type): an MPC re-plan
    transfers the same options every time, 0.6 ms of a 25 ms re-plan (session 30)."""
    def transfer():
        return ILQROptions(*jax.device_put(tuple(np.asarray(v) for v in options)))
    try:
        key = tuple((type(v), v) for v in options)
        hit = _TRACED.get(key)
    except TypeError:           # an unhashable field (an array): transferred each time
        return transfer()
    if hit is None:
        if len(_TRACED) >= 256:
            _TRACED.clear()
        hit = _TRACED[key] = transfer()
    return hit


_TRACED: dict = {}
""":func:`traced_options`' arrays of the options seen (immutable, so shared), at most 256."""


def first_nonfinite(arrays):
    """``(phase, node)`` of the first non-finite entry of per-phase arrays (leading axis:
    nodes), or ``None`` where all are finite."""
    for j, a in enumerate(arrays):
        bad = ~np.isfinite(np.asarray(a, dtype=float).reshape(np.shape(a)[0], -1)).all(axis=1)
        if bad.any():
            return j, int(np.argmax(bad))
    return None


def _hold_last_finite(xs):
    """States from the first non-finite one on held at the last finite state (only for a
    ``NON_FINITE`` solution, whose message says from where); where no state before them is
    finite (a non-finite initial state) they stay as they are, not zeros."""
    out, last = [], None
    for a in xs:
        a = np.array(a, dtype=float)
        for k in range(a.shape[0]):
            if np.all(np.isfinite(a[k])):
                last = a[k]
            elif last is not None:
                a[k] = last
        out.append(a)
    return tuple(out)


def _checked(status: Status, xs, us, gains, rollout_finite: Optional[bool] = None):
    """``(status, message, xs)``: a non-finite gain, control or state of a finished solve is
    the status ``NON_FINITE`` with a message naming the phase and node, never a zero. The
    states of a ``NON_FINITE`` solution are returned held at their last finite value from
    that node on (the message says so); its gains are left as they are. ``rollout_finite``:
    every state and control is finite (computed where not given)."""
    message = MESSAGES[status]
    if rollout_finite is None:
        rollout_finite = first_nonfinite(xs) is None and first_nonfinite(us) is None
    if status != Status.NON_FINITE or rollout_finite:
        for what, arrays in (("feedback gain", gains), ("control", us), ("state", xs)):
            where = first_nonfinite(arrays)
            if where is not None:
                status = Status.NON_FINITE
                message = (f"the {what} of phase {where[0]}, node {where[1]} is not finite "
                           f"(NaN or inf in the local model or the dynamics): the result is "
                           f"not a solution")
                break
        else:
            if status == Status.NON_FINITE:     # the step found its local model NaN
                message = ("the local model at the last iterate is not finite (NaN in a "
                           "gradient or Hessian of the cost, or in a Jacobian of the "
                           "dynamics or a reset) while its rollout is: the result is that "
                           "iterate, not a solution")
    where = first_nonfinite(xs)
    if status == Status.NON_FINITE and where is not None:
        message += (f"; the states from phase {where[0]}, node {where[1]} on are not finite "
                    + ("and are shown held at the last finite state" if where != (0, 0) else
                       "(the initial state: no finite state to hold, shown as they are)"))
        xs = _hold_last_finite(xs)
    return status, message, tuple(np.asarray(a, dtype=float) for a in xs)


def make_solution(problem: HybridProblem, data: ProblemData, state: ILQRState, options,
                  status: Status, history: list, beta=None, info=None,
                  iterations: Optional[int] = None) -> Solution:
    """Build a :class:`Solution` from a finished state, whose ``L`` are the gains at its own
    trajectory (the end of :func:`~stiffopt.ilqr.ilqr_loop` with ``final_gains``, or
    :func:`finish`). Non-finite values are reported, not repaired (:func:`_checked`)."""
    L, xs, us, iteration = jax.device_get((state.L, state.xs, state.us, state.iteration))
    # the cost of a finite rollout is kept (a NaN local model ends a solve NON_FINITE at a
    # finite iterate); a non-finite rollout has none
    finite = first_nonfinite(xs) is None and first_nonfinite(us) is None
    breakdown = None if status == Status.NON_FINITE and not finite else \
        jax.device_get(jit_cost_breakdown(problem, data, state.xs, state.us))
    gains = tuple(np.asarray(a) for a in L)
    status, message, xs = _checked(status, xs, us, gains, finite)
    if status == Status.NON_FINITE and finite and breakdown is not None and \
            first_nonfinite(gains) is None and not np.isfinite(float(breakdown.total)):
        # finite states and controls with a NaN or inf cost: a cost term (or a parameter of
        # one) is not finite; "its rollout is finite" alone read as a finite cost
        message = (f"the cost of the last iterate is not finite (J = {float(breakdown.total)}: "
                   f"NaN or inf in a cost term or in a parameter it uses; the states and "
                   f"controls are finite): the result is that iterate, not a solution")
    info = dict(info or {})
    if status != Status.NON_FINITE:
        # the regularization of the returned gains (with_final_gains): 0 is the
        # unregularized model's; a large one (the relative unit of a failed pass can make it
        # 1e14, docs/findings.md "Session 37") gives gains near zero, a law near open loop
        info["gains_mu"] = float(jax.device_get(state.mu))
    if status == Status.NON_FINITE and int(state.status) != int(Status.NON_FINITE) and \
            info.get("gradient") is not None and not np.all(np.isfinite(info["gradient"])):
        # a temporal solve whose gradient of J* is not finite at a finite inner solve
        message = ("the gradient of J* in the outer variables is not finite "
                   "(info['gradient']: NaN or inf in a derivative of the duration cost, or of "
                   "the dynamics or costs with respect to the durations or free parameters) "
                   "where the inner solve is finite: the result is the solve at that timing, "
                   "not a stationary one")
    if status == Status.CONVERGED and "stop_test" in info:     # which test fired, by name
        message = converged_message(info, state, options)
    if info.get("indefinite_gains"):
        message += ("; its feedback gains were computed with some Q_uu replaced by the "
                    "identity (indefinite up to mu_max, INDEFINITE_GAINS)")
    if status == Status.INDEFINITE_GAINS and info.get("stopped_as"):
        stopped = Status[info["stopped_as"]]
        message += (f"; the iteration itself ended {stopped.name}: "
                    + MESSAGES[stopped].split(" (")[0])
    inner = info.get("inner_status")
    joint = info.get("temporal", {}).get("method") == "joint"      # one iLQR, no inner solve
    cap = info.get("temporal", {}).get("max_outer")
    if status == Status.MAX_ITERATIONS and not joint and cap is not None and \
            info.get("outer_iterations", 0) >= int(cap):
        # which cap, and how far from stationary (a new user read it as the inner one's)
        g = info.get("free_gradient_max")
        message += (f"; the outer loop reached temporal.max_outer = {int(cap)}"
                    + (f" with the largest |dJ*/dv| {g:.3g} of the variables not held on a "
                       f"bound (info['gradient']): raise max_outer, or start elsewhere "
                       f"(solve_multistart)" if g is not None and np.isfinite(g) else
                       " (its last gradient not computed)"))
    if inner not in (None, Status.CONVERGED.name) and not joint and status in (
            Status.NO_PROGRESS, Status.MAX_ITERATIONS):
        # the outer message says the timing was re-solved; say how that solve ended
        message += (f"; the inner solve at that timing ended {inner}, not at the full "
                    f"inner tolerance (info['inner_status'])")
    if info.get("durations_at_bound"):
        message += ("; durations at a bound of temporal.duration_bounds: " + ", ".join(
            f"phase {j} at its {side} bound {d:.6g} s" for j, side, d in
            info["durations_at_bound"]) + " (the optimum may lie beyond it)")
    if info.get("params_at_bound"):
        message += ("; parameters at a bound of temporal.param_bounds: " + ", ".join(
            f"{name} at its {side} bound {val:.6g}" for name, side, val in
            info["params_at_bound"]) + " (the optimum may lie beyond it)")
    if state.gaps is not None and status != Status.NON_FINITE:
        status, message = _with_gaps(status, message, jax.device_get(state.gaps), xs, info)
    durations = np.asarray(data.durations, dtype=float)
    if breakdown is None:
        terms = {"terminal": float("inf"),
                 "via": [float("inf") if tr.via_cost is not None else 0.0
                         for tr in problem.transitions],
                 "running": [float("inf")] * problem.num_phases,
                 "duration": float("inf") if problem.duration_cost is not None else 0.0}
        cost = float("inf")
    else:
        terms = {"terminal": float(breakdown.terminal),
                 "via": np.asarray(breakdown.via, dtype=float).tolist(),
                 "running": np.asarray(breakdown.running, dtype=float).tolist(),
                 "duration": float(breakdown.duration)}
        cost = float(breakdown.total)
    return Solution(
        x=xs, u=tuple(np.asarray(a) for a in us), gains=gains,
        t=time_grids(problem, durations), durations=durations, cost=cost, cost_terms=terms,
        status=status, message=message,
        iterations=int(iteration) if iterations is None else iterations,
        history=history, beta=beta, params=_to_numpy(data.params), info=info,
        bounds=tuple(np.asarray(b, dtype=float) for b in jax.device_get((data.u_min,
                                                                        data.u_max))))


def stop_test(state: ILQRState, options) -> str:
    """Which test ended a ``CONVERGED`` iLQR solve (``Solution.info["stop_test"]``, or
    ``info["inner_stop_test"]`` of a temporal solve): ``"stationarity"`` (the model's
    predicted reduction below ``tol * |J|``), ``"stall at model precision"`` (``stall_iter``
    accepted steps without progress where the unregularized Newton decrement is below
    ``stall_stationary * |J|``) or ``"early_tol"`` (the looser tolerance of the outer loop's
    inner solves, where the timing was not re-solved at the full one)."""
    if bool(jax.device_get(converged_to(state, options.tol))):   # it fired (maybe with a stall)
        return "stationarity"
    if int(jax.device_get(state.stalled)) >= options.stall_iter:
        return "stall at model precision"
    return "early_tol"


OUTER_TESTS = {
    "quasi-Newton": ("the outer loop's step or trust radius fell below its tol ({tol:g}) at a "
                     "timing where its quasi-Newton step and its gradient of J* are small"),
    "finite differences": ("the outer loop's step or trust radius fell below its tol ({tol:g}) "
                           "at a timing where its finite-difference Newton step and gradient "
                           "of J* are small (its steps had collapsed on rejections after a "
                           "restart, which switched it to finite differences)"),
    "step": ("the outer loop's gradient step (eq. 30) fell below its tol ({tol:g}; this rule "
             "has no stationarity test)"),
}
"""``Solution.info["stop_test"]`` of a ``CONVERGED`` temporal solve: the outer loop's test."""


def converged_message(info: dict, state: ILQRState, options) -> str:
    """The message of a ``CONVERGED`` solution naming the test that ended it, with its
    numbers (``info["stop_test"]``; a temporal solve's outer test and ``inner_stop_test``)."""
    inner = info.get("inner_stop_test", info.get("stop_test"))
    # the tests' own scale: |J| floored at ilqr.SCALE_FLOOR
    scale = max(abs(float(jax.device_get(state.cost + state.dcost))), SCALE_FLOOR)
    measure = float(jax.device_get(state.expected))
    if inner == "stall at model precision":
        text = (f"converged at the local model's precision: {options.stall_iter} accepted "
                f"steps in a row lowered J by less than stall_tol * |J| where the "
                f"unregularized Newton decrement is {measure:.3g} <= stall_stationary * |J| "
                f"({options.stall_stationary:g} * {scale:.6g}); the tol test did not fire")
    elif inner == "early_tol":
        text = (f"converged to the outer loop's looser inner tolerance (early_tol; the "
                f"predicted reduction {measure:.3g}, tol * |J| = {options.tol * scale:.3g}): "
                f"not re-solved at the full one (temporal.final_resolve off)")
    else:
        text = (f"converged: stationary point (the reduction the local model predicts along "
                f"the step, {measure:.3g}, is below tol * |J| = {options.tol:g} * "
                f"{scale:.6g})")
    outer = info.get("inner_stop_test") and OUTER_TESTS.get(info.get("stop_test"))
    if not outer:
        return text
    g = info.get("free_gradient_max")
    if g is None:
        g = float(np.abs(np.asarray(info.get("gradient") or [0.0], dtype=float)).max())
    grad = (f"largest |dJ*/dv| {g:.3g} of the variables not held on a bound" if np.isfinite(g)
            else "its gradient not computed at the last step")
    if info.get("gradient_corrected") is False:
        grad += (", the envelope gradient: its correction for the inner solve's control "
                 "error was not positive definite")
    return (f"converged: {outer.format(tol=info['temporal']['tol'])} ({grad}, "
            f"info['gradient']); the inner solve there: " + text.replace("converged: ", "", 1))


def _with_gaps(status, message, gaps, xs, info):
    """``(status, message)`` of a multiple-shooting solve: ``INFEASIBLE`` where its gaps are
    still open (an interrupted solve keeps ``INTERRUPTED`` and says so); ``info["max_gap"]``
    the largest gap."""
    closed, largest, (j, k) = gap_report(gaps, xs)
    info["max_gap"] = largest
    if closed:
        return status, message
    where = f"largest |gap| {largest:.3g} at phase {j}, node {k}"
    if status == Status.INTERRUPTED:
        return status, f"{message}; the multiple-shooting gaps are still open ({where})"
    return Status.INFEASIBLE, (f"{MESSAGES[Status.INFEASIBLE]}; {where}; the iteration ended "
                               f"as {status.name}: {message}")


def with_final_gains(state: ILQRState, status, gains_at) -> ILQRState:
    """The one route to a result's feedback gains (Algorithm 1's output): ``state`` with the
    final ``status`` and the gains ``l, L`` at its own trajectory.

    Args:
        status: the final :class:`Status` (a ``NON_FINITE`` state is returned as it is).
        gains_at: a compiled function that, on a finished state, only recomputes the gains
            at its trajectory -- :func:`~stiffopt.ilqr.ilqr_step` (the fixed-time solve) or the temporal
            loop's inner solve with ``max_iter = 0`` -- so the gains need no code of their own.

    The gains are always recomputed, never those of a last step that moved nothing: that
    step computed them at its own regularization (mu grown by rejections), not at
    ``gains_mu`` (session 37: ``gains_mu`` 0, 10 and 1e8 gave the same gains where the last
    step was rejected).

    Returns:
        the state, its status ``INDEFINITE_GAINS`` where the gains' pass had to replace
        some :math:`Q_{uu}` by the identity.
    """
    if int(status) == int(Status.NON_FINITE):
        return state
    state = state._replace(status=jnp.asarray(int(status), jnp.int32))
    out = gains_at(state)
    flagged = int(out.status) == int(Status.INDEFINITE_GAINS)
    # mu: the gains' own regularization (Solution.info["gains_mu"])
    return state._replace(l=out.l, L=out.L, alpha=jnp.zeros_like(state.alpha), mu=out.mu,
                          status=out.status if flagged else state.status)


def interrupted_stays(stopped: Status, status: Status, info: dict) -> Status:
    """The status of a solve whose loop ended ``stopped`` and whose final gains' pass gave
    ``status``. Where the gains came out indefinite (``INDEFINITE_GAINS``) the reason the
    loop stopped is kept, never erased: an ``INTERRUPTED`` solve stays ``INTERRUPTED``
    (callers act on it: Ctrl-C, the MPC's time budget) with ``info["indefinite_gains"]``;
    any other is ``INDEFINITE_GAINS`` with ``info["stopped_as"]`` the loop's own status
    (``CONVERGED``, ``MAX_ITERATIONS``, ...; the message says both, :func:`make_solution`)."""
    if status == Status.INDEFINITE_GAINS and stopped != Status.INDEFINITE_GAINS:
        if stopped == Status.INTERRUPTED:
            info["indefinite_gains"] = True
            return Status.INTERRUPTED
        info["stopped_as"] = Status(int(stopped)).name
    return status


def finish(problem: HybridProblem, data: ProblemData, state: ILQRState, opts,
           status: Status, ahead: Optional[ILQRState] = None, row=None) -> ILQRState:
    """``state`` with the final ``status`` and the gains at its trajectory
    (:func:`with_final_gains`): one more call of the compiled iLQR step,
    which on a finished state only recomputes the gains (no code of its own to compile).
    ``ahead``: that call already made (:func:`~stiffopt.driver.drive`'s lookahead), used
    where ``status`` is the state's own (so its input was the same state); ``row``: the
    solve's :func:`jit_chunk` row (default :data:`FIXED_ROW`), so that the call is the
    solve's own compiled program."""
    own = ahead is not None and int(state.status) == int(status)
    return with_final_gains(state, status, (lambda s: ahead) if own else
                            (lambda s: jit_chunk(problem, row or FIXED_ROW, data, s, opts, ONE)[0]))


def _to_numpy(p):
    return jax.tree_util.tree_map(lambda a: np.asarray(a), p)


HEADER = f"{'iter':>5} {'cost':>14} {'expected':>11} {'reduction':>11} {'mu':>9} {'alpha':>8}"


def iteration_row(s: ILQRState) -> str:
    return (f"{int(s.iteration):5d} {float(s.cost):14.8g} {float(s.expected):11.3e} "
            f"{float(s.dcost):11.3e} {float(s.mu):9.2e} {float(s.alpha):8.4f}")


def state_summary(state: ILQRState) -> dict:
    """The history row of an iteration (the first has only its cost)."""
    row = {"iteration": state.iteration, "cost": state.cost, "expected": state.expected,
           "mu": state.mu, "alpha": state.alpha}
    if state.gaps is not None:
        row["max_gap"] = max_gap(state.gaps)
    return row


_ROW = PackedSummary(state_summary)

CHUNK = 16
"""Iterations of the fixed-time solve per compiled call (:func:`~stiffopt.driver.drive`'s
``chunk``): each call costs a dispatch and a transfer (about 0.5 ms on a 2-core CPU, as
much as a small problem's iteration); 16 keeps a Ctrl-C or a progress row within a
fraction of a second on problems whose iteration takes milliseconds."""
ONE = np.int32(1)


def _chunk(problem: HybridProblem, row, data: ProblemData, state: ILQRState, opts, limit):
    """Up to ``limit`` iLQR iterations with their history rows (:func:`chunk_loop`);
    ``row``: ``(PackedSummary, its static arguments)``, e.g. ``(_ROW, ())``."""
    packed, args = row
    return chunk_loop(lambda s: ilqr_step(problem, data, s, opts),
                      lambda s: packed.traced(s, *args), CHUNK, limit, state)


jit_chunk = jax.jit(_chunk, static_argnums=(0, 1))
FIXED_ROW = (_ROW, ())


class FixedTimeHistory(History):
    def first(self, state, row):
        self.append({k: row[k] for k in ("iteration", "cost", "max_gap") if k in row})


def solve(problem: HybridProblem, u_init=None, *, x_init=None,
          options: Optional[ILQROptions] = None, durations=None, params=None,
          verbose: bool = False, callbacks=()) -> Solution:
    """Optimize the controls of a hybrid problem for fixed phase durations (eqs. 12-27).

    Args:
        problem: the :class:`~stiffopt.HybridProblem`.
        u_init: initial control guess (see :func:`initial_controls`).
        x_init: initial state trajectory guess, one ``(N_j+1, n)`` array per phase (e.g.
            :func:`~stiffopt.straight_line_guess`): a multiple-shooting start whose gaps the
            iterations close (FDDP, :mod:`stiffopt.shooting`); ``None`` (default) starts from
            the rollout of ``u_init``.
        options: :class:`~stiffopt.ILQROptions`.
        durations: ``(K+1,)`` phase durations overriding the nominal ones.
        params: parameters overriding ``problem.params``.
        verbose: print an iteration table (installs the
            :class:`~stiffopt.driver.IterationTable` callback) and the solution.
        callbacks: further :class:`~stiffopt.driver.Callback` objects, called with
            ``(state, row)`` after every iteration.

    Returns:
        :class:`~stiffopt.Solution` with the feedback law ``u_opt + L_opt (x - x_opt)``.
    """
    options = check_options(options)
    data = problem.data(durations=durations, params=params)
    us0 = initial_controls(problem, u_init)
    xs0 = initial_states(problem, x_init)
    opts = traced_options(options)
    t0 = time.perf_counter()
    history = FixedTimeHistory()
    cbs = [history] + ([IterationTable(HEADER, lambda s, row: iteration_row(s))] if verbose else [])
    init = (lambda us: jit_init(problem, data, us, opts)) if xs0 is None else \
        (lambda us: jit_init_guess(problem, data, us, xs0, opts))
    state, status, ahead = drive(init, lambda s, k: jit_chunk(problem, FIXED_ROW, data, s, opts, k), us0,
                                 cbs + list(callbacks), _ROW, lookahead=True, chunk=CHUNK)
    state = finish(problem, data, state, opts, status, ahead)
    info = {"solve_time_s": time.perf_counter() - t0, "options": options._asdict(),
            "integrator": problem.integrator, "num_steps": list(problem.num_steps)}
    status = interrupted_stays(status, Status(int(state.status)), info)
    if status == Status.CONVERGED:
        info["stop_test"] = stop_test(state, options)
    sol = make_solution(problem, data, state, options, status, list(history), info=info)
    if verbose:
        print(sol)
    return sol


def _batched_loop(problem, data, us, opts):
    return jax.vmap(lambda d, u: ilqr_loop(problem, d, ilqr_init(problem, d, u, opts), opts))(
        data, us)


def batch_controls(problem: HybridProblem, data_batch: ProblemData, u_init_batch):
    """``(B, us)``: the batch size of ``data_batch`` and its initial controls as per-phase
    ``(B, N_j, m)`` float64 arrays, or a ValueError naming what does not fit: leaves
    without one leading batch axis of size >= 1, a phase's controls of another shape (a
    guess on another grid would be solved as another problem, and JAX's indexing would
    repeat the last guess for missing elements), non-finite controls."""
    leaves = jax.tree_util.tree_leaves(data_batch)
    sizes = {int(np.shape(a)[0]) if np.ndim(a) else None for a in leaves}
    if len(sizes) != 1 or None in sizes or min(sizes) < 1:
        raise ValueError(f"data_batch: expected ProblemData whose leaves share one leading "
                         f"batch axis of size >= 1, received leading sizes "
                         f"{sorted(sizes, key=str)}")
    B = sizes.pop()
    for b in range(B):      # every element as HybridProblem.data would have built it
        check_data(problem, jax.tree_util.tree_map(lambda a: a[b], data_batch),
                   f"data_batch[{b}]")
    us = tuple(u_init_batch)
    if len(us) != problem.num_phases:
        raise ValueError(f"u_init_batch: expected one array per phase ({problem.num_phases}), "
                         f"received {len(us)}")
    out = []
    for j, (u, N) in enumerate(zip(us, problem.num_steps)):
        want = (B, N, problem.control_dim)
        if np.shape(u) != want:
            raise ValueError(f"u_init_batch[{j}]: expected shape {want} (batch, steps of "
                             f"phase {j}, controls), received {np.shape(u)}")
        if not np.all(np.isfinite(np.asarray(u, dtype=float))):
            raise ValueError(f"u_init_batch[{j}]: expected finite values, received non-finite")
        out.append(jnp.asarray(u, dtype=jnp.float64))
    return B, tuple(out)


def solve_batch(problem: HybridProblem, data_batch: ProblemData, u_init_batch, *,
                options: Optional[ILQROptions] = None) -> ILQRState:
    """Fixed-time iLQR ``vmap``-ed over a batch of problem data.

    Args:
        data_batch: :class:`~stiffopt.ProblemData` whose leaves carry a leading batch axis.
        u_init_batch: per phase ``(B, N_j, m)`` initial controls.

    Returns:
        the batched final :class:`~stiffopt.ilqr.ILQRState` (``.cost``, ``.xs``, ``.us``,
        ``.status``, ...).
    """
    options = check_options(options)
    _, us = batch_controls(problem, data_batch, u_init_batch)
    return _jit_batched_loop(problem, data_batch, us, traced_options(options))


_jit_batched_loop = jax.jit(_batched_loop, static_argnums=0)
