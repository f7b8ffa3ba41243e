"""Settings of Algorithm 1's outer loop and their validation (before anything is traced).

:func:`resolve` turns the user's :class:`TemporalOptions` into the two halves the compiled
code takes: the static :class:`~stiffopt.temporal.variables.OuterVariables` and update rule
(hashed: they select compiled code) and the traced :class:`OuterSettings` (numbers: changing
them never recompiles).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Optional, Sequence

import jax.numpy as jnp
import numpy as np

from ..checks import is_integer
from .updates import METHODS, Update, update_rule
from .variables import OuterVariables, get_param, has_param


@dataclass(frozen=True)
class TemporalOptions:
    """Settings of the outer (temporal) loop of Algorithm 1.

    Attributes:
        method: ``"quasi-newton"`` (Algorithm 1's outer loop with quasi-Newton steps),
            ``"gradient"`` (the paper's eq. 30), or ``"joint"``: the durations as decisions
            of one iLQR on a time-scaled problem (:mod:`stiffopt.temporal.joint`; durations
            only, no ``free_params``).
        free: which phase durations are optimized (``None``: all).
        duration_bounds: ``(lo, hi)``, each a number or ``(K+1,)``; default
            ``(nominal/4, 4*nominal)`` of the durations the solve starts from (the
            ``durations=`` of :func:`~stiffopt.solve_spatiotemporal` where given).
        free_params: paths of scalar entries of a dict ``params`` optimized with the
            durations: a key (``("u2",)`` for fixed stiffness) or a path into a nested
            NamedTuple or dict (``"act.kappa"``, ``"act.B"``). The gradient is exact for
            parameters the initial state ``problem.x0`` does not depend on (it is data, not
            a function of ``params``; ``problem.initial_state`` may map it) and that no
            control bound depends on (the bounds are numbers of the problem).
        log_params: those of ``free_params`` optimized as :math:`\\log\\theta` (positive
            physical constants: one trust radius is then a relative change of every one).
        param_bounds: ``{name: (lo, hi)}`` for ``free_params`` (in the parameter's units;
            for ``log_params`` both must be > 0).
        max_outer: maximum outer iterations (100: a flat :math:`J^*(\tau)` is approached
            linearly by the quasi-Newton steps; the suite's small free-T cart-pole took 68).
        tol: stop when the outer step (in log-duration / parameter units) is below it.
        learning_rate: :math:`\\eta` of eq. 30 (``"gradient"`` only).
        trust_radius: initial and maximum step of ``"quasi-newton"``.
        inexact_tol: loosest tolerance of the inner solves while the timing still moves
            (an inner solve reached by step ``s`` from a timing of gradient ``g`` may stop at
            ``min(inexact_tol, INNER_ACCURACY |g . s| / |J|)`` once its cost is below the
            current one, :func:`~stiffopt.temporal.inner.inner_options`); ``None`` solves
            every inner problem to the iLQR ``tol``.
        exact_hessian: start the quasi-Newton matrix from the exact Hessian of
            :math:`J^*` (:func:`~stiffopt.temporal.optimal_cost_derivatives`); ``False``
            starts it from a scaled identity, which skips compiling the second-order
            derivatives (the swing's first solve compiles in 10.5 instead of 15 s) at the
            price of more inner iterations.
        gradient_at_cap: compute the outer derivatives after the last iteration
            ``max_outer`` allows. They serve only the stop test there and the reported
            gradient; ``False`` skips them: that iteration's step is kept or rejected on
            its cost, ``Solution.info["gradient"]`` is NaN where it was kept, and the
            status is ``MAX_ITERATIONS`` unless the rule stopped without the gradient.
            The receding-horizon controller's re-plans (``max_outer`` 1-4) skip them
            (:mod:`stiffopt.mpc`). Solves from Python only: the batched solve always
            computes them.
        initial_hessian: ``None`` (default), or an ``(nv, nv)`` symmetric positive definite
            matrix, the Hessian of :math:`J^*` in the outer variables (log free durations,
            then free parameters) that starts the quasi-Newton matrix instead of the exact
            one: the first outer derivatives are then the gradient only. For a sequence of
            similar solves, e.g. re-plans of one movement (:mod:`stiffopt.mpc`,
            ``MPCOptions.hessian_reuse``), with the last solve's
            ``Solution.info["outer_hessian"]``. ``"quasi-newton"`` only; solves from Python
            only (not the batched solve).
        final_resolve: where the kept inner solve did not meet the full iLQR tolerance,
            solve it again there before the result (default;
            :func:`~stiffopt.temporal.loop.final_solve`). ``False`` returns the kept inner
            solve as it is, with only its feedback gains computed: for a compute budget
            that the extra solve would exceed (``MPCOptions.final_resolve``); its status then
            says how that inner solve ended (``info["inner_status"]``).
    """

    method: str = "quasi-newton"
    free: Optional[Sequence[bool]] = None
    duration_bounds: Optional[tuple] = None
    free_params: Sequence[str] = ()
    log_params: Sequence[str] = ()
    param_bounds: dict = field(default_factory=dict)
    max_outer: int = 100
    tol: float = 1e-5
    learning_rate: float = 0.01
    trust_radius: float = 0.1
    inexact_tol: Optional[float] = 1e-4
    exact_hessian: bool = True
    gradient_at_cap: bool = True
    initial_hessian: Optional[object] = field(default=None, compare=False)
    final_resolve: bool = True

    def as_dict(self) -> dict:
        """The settings as JSON-ready values (``Solution.info["temporal"]``)."""
        return {"method": self.method, "free": None if self.free is None else list(self.free),
                "duration_bounds": None if self.duration_bounds is None else
                [np.asarray(b).tolist() for b in self.duration_bounds],
                "free_params": list(self.free_params), "log_params": list(self.log_params),
                "param_bounds": {k: [float(b) for b in v] for k, v in self.param_bounds.items()},
                "max_outer": self.max_outer,
                "tol": self.tol, "learning_rate": self.learning_rate,
                "trust_radius": self.trust_radius, "inexact_tol": self.inexact_tol,
                "exact_hessian": self.exact_hessian,
                "gradient_at_cap": self.gradient_at_cap,
                "initial_hessian": None if self.initial_hessian is None else
                np.asarray(self.initial_hessian, float).tolist(),
                "final_resolve": self.final_resolve}


class OuterSettings(NamedTuple):
    """The traced numbers of the outer loop (all arrays)."""

    nominal: jnp.ndarray     # (K+1,) nominal durations (beta = nominal / durations, eq. 29)
    lo: jnp.ndarray          # (nv,) bounds of the outer variables (log durations, params)
    hi: jnp.ndarray
    tol: jnp.ndarray         # outer step tolerance
    eta: jnp.ndarray         # learning rate of eq. 30
    radius_max: jnp.ndarray  # initial and largest trust radius
    max_outer: jnp.ndarray
    inexact: jnp.ndarray     # loosest inner tolerance (0: every inner solve at tol)


def _bad(name, expected, received):
    from ..checks import invalid
    return invalid(f"temporal.{name}", expected, received)


def _check_hessian(t: TemporalOptions, nv: int) -> None:
    """``initial_hessian``: quasi-Newton only, ``(nv, nv)``, finite, symmetric (to 1e-8 of
    its largest entry) and positive definite (a Cholesky factor exists)."""
    if t.method != "quasi-newton":
        raise _bad("initial_hessian", "None with method " + repr(t.method) +
                   " (it starts the quasi-Newton matrix)", "a matrix")
    try:
        H = np.asarray(t.initial_hessian, dtype=float)
    except (TypeError, ValueError):
        raise _bad("initial_hessian", f"a ({nv}, {nv}) matrix",
                   type(t.initial_hessian).__name__) from None
    if H.shape != (nv, nv):
        raise _bad("initial_hessian", f"shape ({nv}, {nv}) (the outer variables)", H.shape)
    if not np.all(np.isfinite(H)):
        raise _bad("initial_hessian", "finite entries", H.tolist())
    if np.max(np.abs(H - H.T), initial=0.0) > 1e-8 * max(np.max(np.abs(H), initial=0.0), 1e-300):
        raise _bad("initial_hessian", "a symmetric matrix", H.tolist())
    try:
        np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        raise _bad("initial_hessian", "a positive definite matrix", H.tolist()) from None


def resolve(problem, temporal: Optional[TemporalOptions], data):
    """Validate ``temporal`` against the problem and its data.

    Returns:
        ``(options, variables, update, settings)``: the options (defaults filled in), the
        static :class:`OuterVariables` and :class:`~stiffopt.temporal.updates.Update` rule,
        and the traced :class:`OuterSettings`.

    Raises:
        ValueError: naming the option, the expected and the received value.
    """
    t = TemporalOptions() if temporal is None else temporal
    if not isinstance(t, TemporalOptions):
        raise ValueError(f"temporal: expected stiffopt.TemporalOptions, received "
                         f"{type(t).__name__}")
    if t.method not in METHODS + ("joint",):
        raise _bad("method", f"one of {METHODS + ('joint',)}", repr(t.method))
    K1 = problem.num_phases
    if t.free is not None and not all(isinstance(b, (bool, np.bool_)) for b in t.free):
        raise _bad("free", f"{K1} booleans (True: the duration is optimized)", list(t.free))
    free = (True,) * K1 if t.free is None else tuple(bool(b) for b in t.free)
    if len(free) != K1:
        raise _bad("free", f"{K1} booleans", len(free))
    nominal = np.asarray(data.durations, dtype=float)
    if t.duration_bounds is None:
        lo, hi = nominal / 4.0, nominal * 4.0
    else:
        try:
            lo, hi = (np.broadcast_to(np.asarray(b, dtype=float), (K1,))
                      for b in t.duration_bounds)
        except (TypeError, ValueError):
            raise _bad("duration_bounds", f"(lo, hi), each a number or {K1} numbers (one per "
                       f"phase)", t.duration_bounds) from None
        if np.any(~np.isfinite(lo)) or np.any(lo <= 0) or np.any(~(hi >= lo)):   # NaN too
            raise _bad("duration_bounds", "0 < lo <= hi", f"lo={lo.tolist()}, hi={hi.tolist()}")
        if np.any(nominal < lo) or np.any(nominal > hi):
            raise ValueError(f"durations: expected within temporal.duration_bounds "
                             f"[{lo.tolist()}, {hi.tolist()}], received {nominal.tolist()}")
    idx = tuple(i for i in range(K1) if free[i])
    names = tuple(t.free_params)
    if not idx and not names:
        # nothing to optimize: each update rule failed inside on its empty variables
        raise _bad("free", "at least one True, or free_params (with every duration fixed "
                   "and no parameter free there is nothing to optimize: stiffopt.solve is "
                   "the fixed-time solve)", list(free))
    if names and not isinstance(data.params, dict):
        raise _bad("free_params", "problem.params to be a dict", type(data.params).__name__)
    logs = tuple(t.log_params)
    for nm in logs:
        if nm not in names:
            raise _bad("log_params", f"names among free_params {list(names)}", repr(nm))
    for nm in t.param_bounds:
        if nm not in names:
            raise _bad("param_bounds", f"keys among free_params {list(names)}", repr(nm))
    if len(set(names)) != len(names):
        raise _bad("free_params", "distinct names", list(names))
    plo, phi = [], []
    for nm in names:
        if not has_param(data.params, nm) or np.ndim(get_param(data.params, nm)) != 0:
            raise ValueError(f"temporal.free_params: {nm!r} must name a scalar entry of params")
        val = float(get_param(data.params, nm))
        b = t.param_bounds.get(nm, (0.0 if nm in logs else -np.inf, np.inf))
        lo_b, hi_b = float(b[0]), float(b[1])
        if np.isnan(lo_b) or np.isnan(hi_b) or hi_b < lo_b:
            raise _bad(f"param_bounds[{nm!r}]", "lo <= hi", (lo_b, hi_b))
        if nm in logs and (lo_b < 0 or val <= 0):
            raise _bad(f"param_bounds[{nm!r}]", "lo >= 0 and a value > 0 (log_params)",
                       f"lo={lo_b}, value={val}")
        if not lo_b <= val <= hi_b:
            raise ValueError(f"params[{nm!r}]: expected within temporal.param_bounds "
                             f"[{lo_b}, {hi_b}], received {val}")
        if nm in logs:
            with np.errstate(divide="ignore"):
                lo_b, hi_b = np.log(lo_b), np.log(hi_b)
        plo.append(float(lo_b))
        phi.append(float(hi_b))
    if not is_integer(t.max_outer, 1):
        raise _bad("max_outer", "an integer >= 1", t.max_outer)
    for nm in ("tol", "learning_rate", "trust_radius"):
        v = float(getattr(t, nm))
        if not np.isfinite(v) or v <= 0:
            raise _bad(nm, "a finite number > 0", v)
    if t.inexact_tol is not None and not (np.isfinite(float(t.inexact_tol))
                                          and float(t.inexact_tol) >= 0):
        raise _bad("inexact_tol", "None or a finite number >= 0", t.inexact_tol)
    for nm in ("exact_hessian", "gradient_at_cap", "final_resolve"):
        if not isinstance(getattr(t, nm), (bool, np.bool_)):
            raise _bad(nm, "True or False", repr(getattr(t, nm)))
    variables = OuterVariables(idx, names, logs)
    if t.initial_hessian is not None:
        _check_hessian(t, len(idx) + len(names))
    settings = OuterSettings(
        nominal=jnp.asarray(nominal),
        lo=jnp.asarray(np.concatenate([np.log(lo[list(idx)]), plo])),
        hi=jnp.asarray(np.concatenate([np.log(hi[list(idx)]), phi])),
        tol=jnp.asarray(t.tol), eta=jnp.asarray(t.learning_rate),
        radius_max=jnp.asarray(t.trust_radius), max_outer=jnp.asarray(t.max_outer),
        inexact=jnp.asarray(0.0 if t.inexact_tol is None else float(t.inexact_tol)))
    # "joint" has no outer loop (stiffopt.temporal.joint); its rule is never called
    rule = "quasi-newton" if t.method == "joint" else t.method
    return t, variables, update_rule(rule, bool(t.exact_hessian)), settings


__all__ = ["TemporalOptions", "OuterSettings", "resolve", "Update"]
