r"""Co-design: model parameters optimized with the controls and timing of a set of tasks.

Problem: shared design parameters :math:`\theta` (e.g. the MACCEPA spring constant
``act.kappa`` and lever length ``act.B``), per task :math:`i` its own controls and phase
durations,

.. math::
    \min_{\theta \in [\theta_{lo}, \theta_{hi}]} F(\theta) = \sum_i w_i J_i^*(\theta),\qquad
    J_i^*(\theta) = \min_{\tau_i, U_i} J_i(U_i, \tau_i, \theta),

the inner minimum being Algorithm 1 (:func:`~stiffopt.solve_spatiotemporal`: iLQR inside,
durations outside) for task :math:`i`.

Gradient (exact, no finite differences): by the envelope theorem, at a converged inner
solution :math:`(U_i^*, \tau_i^*)` (stationary, or at the KKT point of the control and
duration boxes, which do not depend on :math:`\theta`),
:math:`dJ_i^*/d\theta = \partial J_i(U_i^*, \tau_i^*, \theta)/\partial\theta`, the
derivative of the discretized rollout cost with controls and durations held fixed. It is
computed by reverse mode through the rollout (:func:`stiffopt.temporal.outer_gradient`)
with the parameters packed as outer variables (:mod:`stiffopt.temporal.variables`: paths
such as ``"act.kappa"``, positive ones as :math:`\log\theta`), so
:math:`\nabla F = \sum_i w_i \nabla J_i^*`. ``tests/test_codesign.py`` checks it against
central differences of re-solved :math:`J^*`.

Outer loop (our choice): a bilevel scheme, SciPy's L-BFGS-B on the packed parameters with
their bounds (in log space for ``log_params``). It is correct for any number of tasks and
needs only the public solver; a joint Newton step over :math:`\theta` and all durations
(block-arrow Hessian) would need fewer inner solves but is not implemented. For a single
task, ``TemporalOptions(free_params=...)`` optimizes the same parameters inside Algorithm 1
with the exact Hessian (``solve_spatiotemporal``). Every inner solve starts from the task's
nominal durations and ``u_init`` (no warm start), so :math:`F(\theta)` is one deterministic
function of :math:`\theta`, as the line search assumes.

Which parameters: those the dynamics and costs read from ``params``. Not the initial state:
``problem.x0`` is data (the brachiator's hanging posture is computed in NumPy from the link
lengths), so parameters it depends on would get a wrong gradient: :data:`REJECTED` lists
the brachiator's (the ``robot`` lengths and the command ranges of ``act``, which also set
the control bounds) and :func:`solve_codesign` refuses them.

Compiled code: the parameters are traced numbers; a new :math:`\theta` never recompiles
(tested).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import jax
import numpy as np

from .hybrid import HybridProblem, ProblemData
from .ilqr import ILQROptions
from .status import Status
from .temporal import TemporalOptions, solve_spatiotemporal
from .temporal.options import resolve
from .temporal.sensitivities import outer_gradient
from .temporal.variables import OuterVariables, get_param, pack, set_param, with_floats

REJECTED = {"robot.": "the initial state x0 (hanging posture) is computed from the link "
                      "lengths in NumPy, outside the traced code",
            "act.u": "the command ranges are the problem's control bounds (numbers, not a "
                     "function of params)"}
"""Path prefixes :func:`solve_codesign` refuses, with the reason."""

_gradient = jax.jit(outer_gradient, static_argnums=(0, 1))
"""dJ/dv with controls and durations held fixed: one compiled function per structure."""


@dataclass
class CodesignResult:
    """Result of :func:`solve_codesign`.

    Attributes:
        params: ``{path: value}`` optimal design parameters.
        cost: :math:`F = \\sum_i w_i J_i^*` at ``params``.
        costs: ``(B,)`` per-task optimal costs :math:`J_i^*`.
        gradient: ``{path: dF/dtheta}`` at ``params`` (physical units).
        durations: ``(B, K+1)`` per-task optimal durations.
        solutions: per task the :class:`~stiffopt.Solution` at ``params``.
        success, message: SciPy's verdict on the outer problem, ``False`` also where a
            task's solve at the result did not converge or F's gradient there is not small
            (:func:`not_stationary`; the message names them).
        evaluations: number of :math:`F` evaluations (each ``B`` inner solves).
        history: one dict per evaluation (``params``, ``cost``, ``costs``, ``statuses``,
            ``gradient``: dF/dz in the packed design variables, log units for log
            parameters).
    """

    params: dict
    cost: float
    costs: np.ndarray
    gradient: dict
    durations: np.ndarray
    solutions: list
    success: bool
    message: str
    evaluations: int
    history: list = field(default_factory=list)


def _tasks(problem: HybridProblem, data_batch) -> list:
    if data_batch is None:
        return [problem.data()]
    if isinstance(data_batch, ProblemData):
        B = np.shape(data_batch.durations)[0] if np.ndim(data_batch.durations) == 2 else 0
        if B == 0:
            return [data_batch]
        return [jax.tree_util.tree_map(lambda a, b=b: a[b], data_batch) for b in range(B)]
    tasks = list(data_batch)
    if not tasks or not all(isinstance(d, ProblemData) for d in tasks):
        raise ValueError("data_batch: expected a ProblemData (optionally with a leading batch "
                         "axis) or a non-empty sequence of ProblemData, received "
                         f"{type(data_batch).__name__}")
    return tasks


def _check_names(names, logs, bounds):
    if not names:
        raise ValueError("free_params: expected at least one parameter path, received ()")
    for nm in names:
        for prefix, why in REJECTED.items():
            if nm.startswith(prefix):
                raise ValueError(f"free_params: {nm!r} cannot be co-designed: {why}")
    for nm in logs:
        if nm not in names:
            raise ValueError(f"log_params: expected names among free_params {list(names)}, "
                             f"received {nm!r}")
    for nm in bounds:
        if nm not in names:
            raise ValueError(f"param_bounds: expected keys among free_params {list(names)}, "
                             f"received {nm!r}")


def task_gradient(problem: HybridProblem, variables: OuterVariables, solution, x0):
    """``(nv,)`` envelope gradient :math:`dJ^*/dv` of one solved task in the packed design
    variables ``v`` (log parameters for ``variables.log_names``), controls and durations
    held at ``solution``'s optimum (module doc)."""
    data = problem.data(durations=solution.durations, params=solution.params, x0=x0)
    data = data._replace(params=with_floats(data.params, variables.param_names))
    return np.asarray(_gradient(problem, variables, pack(variables, data), data,
                                tuple(solution.u)))


def not_stationary(z, g, lo, hi, tol, names) -> list:
    """The design variables whose gradient ``g`` (of F in units of its start value, per unit
    of the packed ``z``) is above ``sqrt(tol)`` where no bound holds them (at a bound, only
    a gradient pushing inward counts): ``["name dF/dz = value", ...]``. L-BFGS-B also stops
    where F stops decreasing, which a cost that jumps between the tasks' local optima does
    at a point of any slope (a new user's jumper: SciPy's success at the start design, the
    slope 0.13 |F| per unit of log c)."""
    held = ((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0))
    bad = (~held) & ~(np.abs(g) <= np.sqrt(tol))       # a NaN slope is not stationary
    return [f"{nm} dF/dz = {g[i]:.3g}" for i, nm in enumerate(names) if bad[i]]


def solve_codesign(problem: HybridProblem, data_batch=None, weights=None, *,
                   free_params: Sequence[str], log_params: Optional[Sequence[str]] = None,
                   param_bounds: Optional[dict] = None, u_init=None,
                   temporal: Optional[TemporalOptions] = None,
                   options: Optional[ILQROptions] = None, max_iter: int = 30,
                   tol: float = 1e-7, verbose: bool = False) -> CodesignResult:
    """Design parameters shared by a weighted set of tasks, each with its own controls and
    durations (module doc).

    Args:
        problem: the :class:`~stiffopt.HybridProblem` (its structure serves every task).
        data_batch: the tasks: a :class:`~stiffopt.ProblemData` with a leading batch axis
            ``B``, a sequence of them (e.g. ``problem.data(params=...)`` per target) or
            ``None`` (the problem's own data, one task). Each task's ``params`` give the
            starting design and its other numbers (target, weights).
        weights: ``(B,)`` task weights :math:`w_i >= 0` (default all 1).
        free_params: paths of the design parameters (``"act.kappa"``, ``"act.B"``).
        log_params: those optimized as :math:`\\log\\theta` (default: all of them).
        param_bounds: ``{path: (lo, hi)}`` (default ``(0, inf)`` for log parameters).
        u_init: initial control guess of every inner solve.
        temporal: :class:`~stiffopt.TemporalOptions` of the inner solves (which durations
            are free, their bounds, inner free parameters such as ``u2``; default
            ``TemporalOptions(trust_radius=0.05)``); it must not free the design
            parameters.
        options: :class:`~stiffopt.ILQROptions` of the inner iLQR.
        max_iter: L-BFGS-B iterations; ``0`` evaluates F and its envelope gradient at the
            start design only (for a check against finite differences; ``success`` is then
            ``False``: nothing was optimized).
        tol: L-BFGS-B's ``ftol`` and ``gtol`` on F in units of its value at the start design
            (so independent of the cost's scale, though relative to the start's F, not to
            the current one: below it SciPy's ftol test is ``tol |F_start|``); ``success``
            also needs the result's projected gradient (same units, per unit of the packed
            variables) below ``sqrt(tol)`` (:func:`not_stationary`).
        verbose: print one line per evaluation.

    Returns:
        :class:`CodesignResult`.

    Raises:
        ValueError: bad arguments (before anything is solved).
    """
    from scipy.optimize import minimize

    names = tuple(free_params)
    logs = names if log_params is None else tuple(log_params)
    bounds = dict(param_bounds or {})
    _check_names(names, logs, bounds)
    temporal = TemporalOptions(trust_radius=0.05) if temporal is None else temporal
    if set(getattr(temporal, "free_params", ())) & set(names):
        raise ValueError(f"temporal.free_params: expected none of the design parameters "
                         f"{list(names)}, received {list(temporal.free_params)}")
    tasks = _tasks(problem, data_batch)
    w = np.ones(len(tasks)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (len(tasks),) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"weights: expected {len(tasks)} finite numbers >= 0, not all 0, "
                         f"received {np.asarray(weights).tolist()}")
    # validated by the temporal layer (paths, scalars, bounds, log bounds), on the first task
    design = TemporalOptions(free=(False,) * problem.num_phases, free_params=names,
                             log_params=logs, param_bounds=bounds)
    _, variables, _, settings = resolve(problem, design, tasks[0])
    lo, hi = np.asarray(settings.lo), np.asarray(settings.hi)
    scipy_bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(b) else b)
                    for a, b in zip(lo, hi)]
    params0 = with_floats(tasks[0].params, names)
    z0 = np.asarray(pack(variables, tasks[0]._replace(params=params0)))
    start = {nm: float(get_param(params0, nm)) for nm in names}

    def to_theta(z):
        # the start design exactly as given (exp(log theta) can differ in the last bit, and
        # a solve whose optimum jumps there would give another F than the user's re-solve)
        if np.array_equal(z, z0):
            return dict(start)
        theta = {}
        for i, nm in enumerate(names):
            theta[nm] = float(np.exp(z[i]) if nm in logs else z[i])
            if nm in bounds and (z[i] <= lo[i] or z[i] >= hi[i]):    # a bound as given
                theta[nm] = float(bounds[nm][0] if z[i] <= lo[i] else bounds[nm][1])
        return theta
    history, best = [], {}

    def evaluate(z):
        theta = to_theta(z)
        sols, g = [], np.zeros(len(names))
        for d in tasks:
            params = d.params
            for nm, val in theta.items():
                params = set_param(params, nm, val)
            prob = problem.replace(x0=np.asarray(d.x0), params=params)
            sol = solve_spatiotemporal(prob, u_init, temporal=temporal, options=options,
                                       durations=np.asarray(d.durations), progress=False)
            sols.append(sol)
        costs = np.array([s.cost for s in sols])
        for wi, s, d in zip(w, sols, tasks):
            g += wi * task_gradient(problem, variables, s, d.x0)
        F = float(w @ costs)
        row = {"params": theta, "cost": F, "costs": costs.tolist(),
               "statuses": [s.status.name for s in sols], "gradient": g.tolist()}
        history.append(row)
        if verbose:
            print(f"{len(history):4d} F={F:.8g} " + " ".join(
                f"{k}={v:.6g}" for k, v in theta.items()) + f" |g|={np.linalg.norm(g):.2e}")
        if np.isfinite(F) and (not best or F < best["F"]):
            best.update(F=F, z=np.array(z), sols=sols, g=g)
        return F, g

    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise ValueError(f"max_iter: expected an integer >= 0, received {max_iter!r}")
    if max_iter == 0:       # SciPy's maxiter = 0 still takes a line-search step: evaluate only
        evaluate(z0)
        res = type("Evaluated", (), {"success": False, "message": (
            "max_iter = 0: F and its gradient at the start design, not optimized")})()
    else:
        # F in units of |F| at the start, so that the tolerances do not depend on the
        # cost's scale (SciPy's ftol divides by max(|F|, 1): absolute for F < 1)
        F0, g0 = evaluate(z0)
        scale = abs(F0) if np.isfinite(F0) and F0 != 0 else 1.0
        cached = {z0.tobytes(): (F0, g0)}

        def scaled(z):
            z = np.asarray(z, dtype=float)
            F, g = cached.pop(z.tobytes(), None) or evaluate(z)
            return F / scale, g / scale

        res = minimize(scaled, z0, jac=True, method="L-BFGS-B", bounds=scipy_bounds,
                       options={"maxiter": int(max_iter), "ftol": float(tol),
                                "gtol": float(tol)})
    if not best:
        raise FloatingPointError(f"co-design: no finite cost was reached (inner statuses "
                                 f"{history[-1]['statuses']})")
    z = best["z"]
    dz = np.array([np.exp(z[i]) if nm in logs else 1.0 for i, nm in enumerate(names)])
    sols = best["sols"]
    unconverged = [f"task {i} {s.status.name}" for i, s in enumerate(sols)
                   if s.status != Status.CONVERGED]
    moving = [] if max_iter == 0 else not_stationary(z, best["g"] / scale, lo, hi, tol, names)
    return CodesignResult(
        params=to_theta(z), cost=best["F"], costs=np.array([s.cost for s in sols]),
        gradient={nm: float(best["g"][i] / dz[i]) for i, nm in enumerate(names)},
        durations=np.array([np.asarray(s.durations) for s in sols]), solutions=sols,
        success=bool(res.success) and not unconverged and not moving,
        message=str(res.message) + ("" if not unconverged else "; the tasks' solves at the "
                                    "result did not all converge: " + ", ".join(unconverged))
        + ("" if not moving else "; but F is not stationary there: " + ", ".join(moving)
           + f" (dF/dz relative to |F| at the start, above sqrt(tol) = {np.sqrt(tol):.1e}; "
           "F may jump between the tasks' local optima near this design: see history)"),
        evaluations=len(history), history=history)


__all__ = ["CodesignResult", "solve_codesign", "task_gradient", "REJECTED"]
