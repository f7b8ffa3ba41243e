r"""Calibration: recover unstated cost weights from reported optimal figures (inverse problem).

Given a *problem family* :math:`F(w)` -- a function from weights to the figures of full
solves (optimal durations, optimal costs :math:`J^*`, task errors) -- and target figures
:math:`F^\dagger` with scales :math:`\sigma`, :func:`calibrate` solves

.. math:: \min_{s}\ \tfrac12 \sum_i \big((F_i(e^{s}) - F_i^\dagger)/\sigma_i\big)^2,
          \qquad s = \log w,\ \log w^{lo} \le s \le \log w^{hi}

with ``scipy.optimize.least_squares`` (trust-region reflective, bounds in log-weight space,
so weights stay positive and the problem is scale-free).

Jacobian, column by column of :math:`\partial r_i/\partial s_k = w_k\,\partial F_i/\partial
w_k/\sigma_i`:

* **envelope** (exact, cheap): for a figure that is the optimal value of the very cost the
  solver minimized, :math:`dJ^*/dw = \partial J(U^*, \tau^*; w)/\partial w` at the converged
  controls (and durations, where they are optimized too): the gradient of the rollout cost
  in the parameters at fixed optimal controls (:func:`cost_parameter_gradient`). The family
  returns these in :attr:`Evaluation.gradients`.
* **finite differences** of full solves (forward, step ``diff_step`` in :math:`\log w`) for
  every other figure: durations, errors, and costs that are not the optimum of the cost
  they report (a sequential, phase-by-phase solution).

Every evaluation is cached (in memory, and in a JSON file when ``cache`` is given), keyed by
the rounded log-weights, so a re-run continues where the last one stopped and the finite
difference points of one iteration are never solved twice.

How well-determined the weights are: the singular values of the scaled Jacobian at the fit
(:attr:`CalibrationResult.singular_values`) and its right singular vectors (directions in
log-weight space; a direction with a small singular value is a combination of weights the
figures barely see), and the linearized standard deviations of the log-weights for unit
residual scale, :math:`\sqrt{\mathrm{diag}((J^TJ)^{+})}`, and the share of each weight that lies
in the Jacobian's null space (:attr:`CalibrationResult.null_share`).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Mapping, NamedTuple, Optional

import jax
import numpy as np
from scipy.optimize import least_squares

from .hybrid import total_cost


RANK_RTOL = 1e-4
"""Singular values below this fraction of the largest count as zero (finite-difference
Jacobians of full solves carry errors of about this relative size)."""


class Evaluation(NamedTuple):
    """The figures of one member of a problem family.

    Attributes:
        figures: ``{name: value}`` (floats; non-finite values are kept, as a status).
        gradients: ``{figure: {weight: dF/dw}}`` exact derivatives in the (linear) weights,
            e.g. envelope derivatives of optimal costs; figures missing here are
            differentiated by finite differences.
        statuses: ``{figure: status name}`` of the solve behind each figure.
    """

    figures: dict
    gradients: dict = {}
    statuses: dict = {}


class CalibrationResult(NamedTuple):
    r"""Outcome of :func:`calibrate`.

    Attributes:
        weights: ``{name: fitted weight}``.
        start: ``{name: starting weight}``.
        figures: ``{name: value at the fit}``; ``targets``: ``{name: (value, scale)}``.
        residuals: ``{name: (F - target)/scale}`` at the fit.
        cost: :math:`\tfrac12\sum r^2` at the fit; ``start_cost`` at the start.
        jacobian: ``(n_figures, n_weights)`` scaled Jacobian in log-weights at the fit.
        singular_values: ``(min(n_figures, n_weights),)`` of ``jacobian``, descending.
        directions: ``(n_weights, n_weights)`` right singular vectors (rows), in log-weights.
        log_std: ``{name: linearized std of log w}`` for unit residual scale, from the
            pseudo-inverse of :math:`J^TJ` (directions the figures do not see are held).
        null_share: ``{name: norm of the weight's log-direction outside the row space of
            the Jacobian}``: 1 = the figures cannot see the weight, 0 = determined.
        jacobian_method: ``{figure: "envelope" | "finite differences"}``.
        statuses: ``{figure: status}`` of the solves at the fit.
        nfev: evaluations of the family (cache hits included); ``solves``: those computed.
        at_bound: names of weights that ended on a bound.
        message: scipy's message.
        history: one dict per evaluation, in order: weights, figures, cost.
    """

    weights: dict
    start: dict
    figures: dict
    targets: dict
    residuals: dict
    cost: float
    start_cost: float
    jacobian: np.ndarray
    singular_values: np.ndarray
    directions: np.ndarray
    log_std: dict
    null_share: dict
    jacobian_method: dict
    statuses: dict
    nfev: int
    solves: int
    at_bound: list
    message: str
    history: list

    def summary(self) -> dict:
        """A JSON-ready dict of the result."""
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                for k, v in self._asdict().items()}


def _check(free, targets):
    if not free:
        raise ValueError("free: expected at least one weight, received none")
    for nm, b in free.items():
        if len(b) != 3:
            raise ValueError(f"free[{nm!r}]: expected (lo, hi, start), received {b!r}")
        lo, hi, x0 = (float(v) for v in b)
        if not (0 < lo <= x0 <= hi < np.inf):
            raise ValueError(f"free[{nm!r}]: expected 0 < lo <= start <= hi < inf, "
                             f"received lo={lo}, hi={hi}, start={x0}")
    if not targets:
        raise ValueError("targets: expected at least one figure, received none")
    for nm, t in targets.items():
        if len(t) != 2 or not np.isfinite(float(t[0])) or not float(t[1]) > 0:
            raise ValueError(f"targets[{nm!r}]: expected (finite value, scale > 0), "
                             f"received {t!r}")


class _Cache:
    """Evaluations keyed by rounded log-weights, optionally persisted to a JSON file."""

    def __init__(self, names, path: Optional[Path], digits=8):
        self.names, self.path, self.digits = list(names), path, digits
        self.store, self.computed = {}, 0
        if path is not None and Path(path).exists():
            from .io import _nonfinite_back     # the NaN figures saved as "nan"
            for row in json.loads(Path(path).read_text()):
                self.store[self.key(np.log([row["weights"][n] for n in self.names]))] = \
                    Evaluation(_nonfinite_back(row["figures"]), row.get("gradients", {}),
                               row.get("statuses", {}))

    def key(self, s):
        return tuple(round(float(v), self.digits) for v in s)

    def get(self, s, family):
        k = self.key(s)
        if k not in self.store:
            w = dict(zip(self.names, np.exp(np.asarray(k))))
            ev = family(w)
            if not isinstance(ev, Evaluation):
                ev = Evaluation(dict(ev))
            self.store[k] = Evaluation({f: float(v) for f, v in ev.figures.items()},
                                       {f: {n: float(g) for n, g in d.items()}
                                        for f, d in ev.gradients.items()}, dict(ev.statuses))
            self.computed += 1
            self.save()
        return self.store[k]

    def save(self):
        if self.path is None:
            return
        rows = [{"weights": dict(zip(self.names, np.exp(np.asarray(k)).tolist())),
                 **{f: (_num(v) if f == "figures" else v) for f, v in e._asdict().items()}}
                for k, e in self.store.items()]
        from .io import atomic_write
        atomic_write(self.path, json.dumps(rows, indent=1))


def _num(d):
    return {k: (float(v) if np.isfinite(v) else str(v)) for k, v in d.items()}


def calibrate(family: Callable[[dict], Evaluation], free: Mapping[str, tuple],
              targets: Mapping[str, tuple], *, diff_step: float = 0.05, max_nfev: int = 20,
              cache=None, verbose: bool = False, xtol: float = 1e-3, ftol: float = 1e-4
              ) -> CalibrationResult:
    """Fit weights so that the family's figures match the targets in least squares.

    Args:
        family: ``family(weights) -> Evaluation`` (or a plain ``{figure: value}`` dict),
            where ``weights`` is ``{name: value}`` for the names in ``free``.
        free: ``{name: (lo, hi, start)}`` positive bounds and start of each free weight.
        targets: ``{figure: (value, scale)}``; residual ``(F - value)/scale``.
        diff_step: forward-difference step in ``log w`` for figures without exact gradients.
        max_nfev: iterations of ``least_squares`` (each one evaluation of the residuals).
        cache: JSON file of evaluations (read if present, appended after every new solve).
        verbose: print one line per new evaluation.
        xtol, ftol: ``least_squares`` tolerances (loose: each evaluation is a full solve).

    Returns:
        :class:`CalibrationResult`.
    """
    _check(free, targets)
    if not (np.isfinite(diff_step) and diff_step > 0):
        raise ValueError(f"diff_step: expected a finite step > 0 in log w, received "
                         f"{diff_step!r}")
    names, figs = list(free), list(targets)
    lo = np.log([float(free[n][0]) for n in names])
    hi = np.log([float(free[n][1]) for n in names])
    s0 = np.log([float(free[n][2]) for n in names])
    tv = np.array([float(targets[f][0]) for f in figs])
    ts = np.array([float(targets[f][1]) for f in figs])
    store = _Cache(names, None if cache is None else Path(cache))
    history, methods = [], {}

    def evaluate(s):
        s = np.clip(s, lo, hi)      # the point evaluated, and recorded, is within the box
        before = store.computed
        ev = store.get(s, family)
        missing = [f for f in figs if f not in ev.figures]
        if missing:
            raise ValueError(f"family: expected figures {figs}, missing {missing}")
        F = np.array([ev.figures[f] for f in figs], dtype=float)
        r = (F - tv) / ts
        history.append({"weights": dict(zip(names, np.exp(s).tolist())),
                        "figures": {f: float(v) for f, v in zip(figs, F)},
                        "cost": float(0.5 * r @ r)})
        if verbose and store.computed > before:
            print("calibrate:", " ".join(f"{n}={w:.4g}" for n, w in zip(names, np.exp(s))),
                  "|", " ".join(f"{f}={v:.5g}" for f, v in zip(figs, F)),
                  f"| cost {0.5 * r @ r:.4g}", flush=True)
        return ev, r

    def fun(s):
        r = evaluate(s)[1]
        return np.where(np.isfinite(r), r, 1e6)

    def jac(s, *_, raw=False):
        """The Jacobian of the residuals in log weights; inside the fit (``raw`` False) a
        non-finite entry is 0 (least squares cannot step on NaN; the result's analysis
        below uses the raw one and names the figures it had to leave out)."""
        ev, r = evaluate(s)
        Jm = np.zeros((len(figs), len(names)))
        fd = [i for i, f in enumerate(figs)
              if not all(n in ev.gradients.get(f, {}) for n in names)]
        for i, f in enumerate(figs):
            methods[f] = "finite differences" if i in fd else "envelope"
            if i not in fd:
                Jm[i] = [np.exp(s[k]) * ev.gradients[f][n] / ts[i] for k, n in enumerate(names)]
        if fd:
            for k in range(len(names)):
                # a step that stays in the box (a clipped one would be divided by the
                # full step); where the box is narrower than diff_step, its wider side
                h = diff_step if s[k] + diff_step <= hi[k] else -diff_step \
                    if s[k] - diff_step >= lo[k] else \
                    (hi[k] - s[k] if hi[k] - s[k] >= s[k] - lo[k] else lo[k] - s[k])
                if h == 0:      # lo == hi: the weight is fixed, its column stays 0
                    continue
                sk = s.copy()
                sk[k] += h
                rk = evaluate(sk)[1]
                Jm[fd, k] = (rk[fd] - r[fd]) / h
        return Jm if raw else np.where(np.isfinite(Jm), Jm, 0.0)

    r0 = evaluate(s0)[1]
    if np.all(lo == hi):
        s_fit, msg = s0, "all weights fixed by their bounds"
    else:
        free_k = lo < hi
        out = least_squares(lambda z: fun(_embed(z, s0, free_k)), s0[free_k],
                            jac=lambda z: jac(_embed(z, s0, free_k))[:, free_k],
                            bounds=(lo[free_k], hi[free_k]), method="trf", max_nfev=max_nfev,
                            xtol=xtol, ftol=ftol, x_scale=1.0)
        s_fit, msg = _embed(out.x, s0, free_k), out.message
    ev, r = evaluate(s_fit)
    Jm = jac(s_fit, raw=True)
    # a figure that is not finite at the fit (its residual, or its row of the Jacobian) is
    # left out of the rank, null_share and log_std and named in the message, never read as
    # a row of zeros (a weight the figures would then seem not to see)
    bad = ~np.isfinite(r) | ~np.all(np.isfinite(Jm), axis=1)
    if np.any(bad):
        msg = (f"{msg}; not finite at the fit: "
               f"{', '.join(f for f, b in zip(figs, bad) if b)} (residual or Jacobian NaN or "
               f"inf: left out of the rank, null_share and log_std"
               + ("; cost is NaN)" if not np.all(np.isfinite(r)) else ")"))
    Jm_ok = Jm[~bad]
    U, sv, Vt = np.linalg.svd(Jm_ok.reshape(-1, len(names)), full_matrices=True)
    tiny = RANK_RTOL * max(sv.max(initial=0.0), 1e-300)
    rank = int(np.sum(sv > tiny))
    # share of each log-weight's unit vector outside the Jacobian's row space (1: the
    # figures do not see the weight at all; 0: fully determined)
    null_share = np.sqrt(np.sum(Vt[rank:] ** 2, axis=0))
    # linearized std (min-norm pseudo-inverse: undetermined directions held at the fit)
    std = np.sqrt(np.maximum(np.diag(np.linalg.pinv(Jm_ok.T @ Jm_ok, rcond=RANK_RTOL ** 2,
                                                    hermitian=True)), 0.0))
    return CalibrationResult(
        weights=dict(zip(names, np.exp(s_fit).tolist())),
        start=dict(zip(names, np.exp(s0).tolist())),
        figures={f: float(ev.figures[f]) for f in figs},
        targets={f: (float(targets[f][0]), float(targets[f][1])) for f in figs},
        residuals={f: float(v) for f, v in zip(figs, r)},
        cost=float(0.5 * r @ r), start_cost=float(0.5 * r0 @ r0), jacobian=Jm,
        singular_values=sv, directions=Vt, log_std=dict(zip(names, std.tolist())),
        null_share=dict(zip(names, null_share.tolist())),
        jacobian_method={f: methods.get(f, "finite differences") for f in figs},
        statuses={f: ev.statuses.get(f, "") for f in figs}, nfev=len(history),
        solves=store.computed,
        at_bound=[n for k, n in enumerate(names)
                  if lo[k] < hi[k] and min(s_fit[k] - lo[k], hi[k] - s_fit[k]) < 1e-6],
        message=str(msg), history=history)


def evaluate_cached(family: Callable[[dict], Evaluation], weights: Mapping[str, float],
                    cache=None) -> Evaluation:
    """``family(weights)``, through the same disk cache as :func:`calibrate` (a file of
    evaluations keyed by the rounded log-weights; ``None``: no cache)."""
    names = list(weights)
    store = _Cache(names, None if cache is None else Path(cache))
    return store.get(np.log([float(weights[n]) for n in names]), family)


def _embed(z, s0, free_k):
    s = s0.copy()
    s[free_k] = z
    return s


def _param_gradient(problem, data, us):
    return jax.grad(lambda p: total_cost(problem, data._replace(params=p), us))(data.params)


_jit_param_gradient = jax.jit(_param_gradient, static_argnums=0)


def cost_parameter_gradient(problem, sol, params=None):
    r"""Envelope derivative of an optimal cost in the problem's parameters.

    At a converged solve, :math:`dJ^*/dp = \partial J(U^*, \tau^*; p)/\partial p`: the
    gradient of the rollout cost (eq. 9) at the solution's controls ``sol.u`` and
    durations ``sol.durations``, holding them fixed (their own change does not enter to
    first order, by optimality; for durations this needs them optimized, or fixed).

    Args:
        problem: the :class:`~stiffopt.HybridProblem` that was solved.
        sol: its :class:`~stiffopt.Solution` (should be ``CONVERGED``).
        params: the parameters of the solve (default ``problem.params``).

    Returns:
        the gradient, a pytree like ``params`` of NumPy arrays.
    """
    data = problem.data(durations=sol.durations, params=params)
    g = _jit_param_gradient(problem, data, tuple(jax.numpy.asarray(u) for u in sol.u))
    return jax.tree_util.tree_map(np.asarray, g)


__all__ = ["Evaluation", "CalibrationResult", "calibrate", "cost_parameter_gradient",
           "evaluate_cached"]
