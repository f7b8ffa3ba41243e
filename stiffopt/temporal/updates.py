r"""Outer updates of Algorithm 1 (line 7): one interface, two rules.

An update rule is a static (hashable) object with the shape of an optax transformation:

* ``init(g, H, ok, settings) -> state``: its state after the first inner solve, from the
  gradient ``g`` and (where ``ok``) the exact Hessian ``H`` of :math:`J^*`;
* ``propose(state, variables, v, g, settings) -> v_new``: the next outer variables, inside
  their bounds;
* ``update(state, v, g, cost, v_new, cost_new, g_new, settings, cost0) -> (accept, state,
  stop)``: whether the inner solve at ``v_new`` is kept, the new state, and the stop code: ``RUNNING``
  (-1), ``CONVERGED`` (a step, or the trust radius, below the tolerance at a point shown
  stationary, or, for the gradient rule, a small step that did not raise the cost) or
  ``NO_PROGRESS`` (below it on rejected steps);
* ``refresh(state, g, H, ok, settings) -> state``: the state with a measured Hessian ``H``
  (where ``ok``) as its model, the step control kept (the outer loop's finite-difference
  model after a collapse, :data:`~stiffopt.temporal.loop.FD_STEPS`);

and two flags the loop reads: ``exact_hessian`` (compute the Hessian at the first solve) and
``inexact_inner`` (whether inner solves may stop early, see
:func:`~stiffopt.temporal.inner.inner_options`). :func:`update_rule` resolves the user's
``method`` once, before anything is traced.

Rules:
    * :class:`GradientStep` -- the paper's eq. 30, :math:`\beta \leftarrow \beta -
      \eta\nabla_\beta J`, with :math:`\beta` kept in the box implied by the duration bounds
      (so it stays > 0); a plain gradient step on free parameters. Its inner solves stay
      exact (an inexact gradient is not caught by a cost test: with loose solves it ran to
      the duration bound on the swing). Beyond the paper, a step that raises the cost is
      rejected and the rate halved (eq. 30's fixed rate diverged on a new user's walker).
    * :class:`QuasiNewton` (default, beyond the paper) -- BFGS in :math:`s = \log\tau` with a
      trust region on the step; a step is kept only if the re-optimized cost decreases.
      Working in :math:`\log\tau` keeps durations positive and makes the problem scale-free.
      The BFGS matrix starts as the inverse exact Hessian at the first solve, so the first
      step is a Newton step.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..ilqr import SCALE_FLOOR
from ..status import RUNNING, Status
from . import variables as var

METHODS = ("quasi-newton", "gradient")


STATIONARY_STEPS = 100.0
"""A stop of the quasi-Newton outer loop is ``CONVERGED`` only if the full step its model asks
for from the kept point is below ``STATIONARY_STEPS * tol`` (log-duration units: with the
default ``tol = 1e-5`` the durations would move by less than 0.1 %)."""

STATIONARY_GRADIENT = 1e-2
"""... and only if the gradient in log units is below ``STATIONARY_GRADIENT * |J|``: no
duration (or parameter) whose 1 % change would lower J by more than 1e-4 of it to first
order. A safety net against a wrong quasi-Newton matrix, loose enough for the gradient's
own accuracy at inexact inner solves (the quick swing ends at 2.2e-3 * |J| with steps of
5e-6; the hop that stopped with an unmoved stance duration had 0.28 * |J|)."""


def _max_abs(s):
    return jnp.max(jnp.abs(s)) if s.shape[0] else jnp.asarray(0.0)


def _inverse_or(H, ok, fallback):
    """``H^-1`` where ``ok``, else ``fallback`` (``H`` is not inverted where not ``ok``)."""
    return jnp.where(ok, jnp.linalg.inv(jnp.where(ok, H, jnp.eye(H.shape[0]))), fallback)


BOUND_TOL = 1e-9
"""An outer variable within this of a bound of its box is on it (log-duration or parameter
units)."""


def outward(v, g, settings):
    """``(nv,)`` bool: the variables on a bound of their box whose gradient points out of it
    (a descent step would leave the box there): the active set of the box constraints."""
    return ((v >= settings.hi - BOUND_TOL) & (g < 0)) | ((v <= settings.lo + BOUND_TOL) & (g > 0))


def projected_newton(Hinv, g, active):
    r"""The quasi-Newton step with the ``active`` variables held on their bounds:
    :math:`d_F = -(H_{FF})^{-1} g_F` on the free set :math:`F`, :math:`d_A = 0`, where
    :math:`H = H_{inv}^{-1}`; by the Schur complement
    :math:`(H_{FF})^{-1} = H^{inv}_{FF} - H^{inv}_{FA} (H^{inv}_{AA})^{-1} H^{inv}_{AF}`.

    The full step :math:`-H_{inv}\,g` moves the free variables by the coupling of the
    active ones' outward gradient, then the box clips the active ones back: a step no model
    asked for (a new user's free stiffness on its upper bound, gradient -0.11 against 5e-3
    for the durations, ended ``NO_PROGRESS`` after 38 outer iterations, session 35)."""
    nv = g.shape[0]
    if nv == 0:
        return g
    y = Hinv @ jnp.where(active, 0.0, g)
    both = active[:, None] & active[None, :]
    z = jnp.linalg.solve(jnp.where(both, Hinv, jnp.eye(nv)), jnp.where(active, y, 0.0))
    return jnp.where(active, 0.0, -(y - Hinv @ jnp.where(active, z, 0.0)))


BFGS_CURVATURE = 1e-12
"""A BFGS update needs :math:`s^T y > ` ``BFGS_CURVATURE`` :math:`|s| |y|` (the cosine of the
step and the gradient change; relative, so the updates do not depend on the cost's scale)."""

STATIONARY_FLOOR = 1e-6
"""... where ``|J|`` is at least ``STATIONARY_FLOOR`` times the cost of the first inner solve
(the start's): below that the gradient test takes this floor instead, and a cost below the
inner solves' absolute floor (:data:`stiffopt.ilqr.SCALE_FLOOR`) is zero to the solver's
precision (the Newton step's test alone decides). A cost driven to zero (a bouncing ball's
exact apex: J 8.9e-23 at the closed-form durations, the gradient 1.8e-8 of rounding) has
no scale of its own, and a test relative to it failed at its exact optimum
(``NO_PROGRESS``, session 36), also where a solve starts at such an optimum (a multistart's
re-solve: there the start's cost is as small, and only a J* below ``SCALE_FLOOR`` passes)."""


def at_bounds(variables, v, lo, hi, durations, params) -> dict:
    """``Solution.info``'s entries for the outer variables left on their box:
    ``{"durations_at_bound": [[phase, "lower" | "upper", duration], ...], "params_at_bound":
    [[name, side, value], ...]}``, each only where some is (the optimum may lie beyond them;
    the outer loop's and the joint solve's messages name them)."""
    v, lo, hi = (np.asarray(a, dtype=float) for a in (v, lo, hi))
    side = np.where(v >= hi - BOUND_TOL, "upper", np.where(v <= lo + BOUND_TOL, "lower", ""))
    nf = len(variables.free_idx)     # durations first, then the free parameters
    out = {}
    at = [[int(j), str(side[i]), float(durations[j])]
          for i, j in enumerate(variables.free_idx) if side[i]]
    if at:
        out["durations_at_bound"] = at
    at_p = [[name, str(side[nf + k]), float(np.asarray(var.get_param(params, name)))]
            for k, name in enumerate(variables.param_names) if side[nf + k]]
    if at_p:
        out["params_at_bound"] = at_p
    return out


def stationary(v, g, Hinv, cost, settings, cost0=0.0):
    """Whether the timing ``v`` with gradient ``g`` and inverse Hessian estimate ``Hinv`` is
    stationary: the Newton step with the variables that press on a bound of the box held
    there (:func:`projected_newton`, then clipped to the box) is below
    :data:`STATIONARY_STEPS` ``* tol`` and the gradient (its inward part at a bound) below
    :data:`STATIONARY_GRADIENT` ``* |J|`` (``|J|`` floored at :data:`STATIONARY_FLOOR`
    times the start's cost ``cost0``; none below :data:`stiffopt.ilqr.SCALE_FLOOR`)."""
    active = outward(v, g, settings)
    g_free = jnp.where(active, 0.0, g)
    newton = jnp.clip(v + projected_newton(Hinv, g, active), settings.lo, settings.hi) - v
    scale = jnp.maximum(jnp.abs(cost), STATIONARY_FLOOR * jnp.abs(cost0))
    return (_max_abs(newton) <= STATIONARY_STEPS * settings.tol) & (
        (_max_abs(g_free) <= STATIONARY_GRADIENT * scale) | (jnp.abs(cost) <= SCALE_FLOOR))


class StepScale(NamedTuple):
    """State of :class:`GradientStep`: the factor on the learning rate (halved by every
    step that does not lower the cost)."""

    scale: jnp.ndarray    # ()


@dataclass(frozen=True)
class GradientStep:
    r"""The paper's gradient step on :math:`\beta` (eq. 30), with a safeguard the paper does
    not have: a step that does not lower :math:`J^*` is rejected and the learning rate
    halved for the steps after it (the fixed rate of eq. 30 diverged on a new user's walker:
    J 94 -> 148 -> 8780 -> 200030 between the duration bounds, every step kept, the result
    2000 times worse than its start; session 35). Where the rate fits the problem no step is
    rejected and the iterates are eq. 30's."""

    exact_hessian: bool = False
    inexact_inner: bool = False

    def init(self, g, H, ok, settings) -> StepScale:
        return StepScale(jnp.asarray(1.0, jnp.float64))

    def propose(self, state, variables, v, g, settings):
        nf = variables.num_durations
        eta = settings.eta * state.scale
        # dJ/dbeta = dJ/dlog(tau) * dlog(tau)/dbeta = g * (-1/beta)
        b = var.beta(variables, v, settings.nominal)
        b_new = b - eta * (g[:nf] * (-1.0 / b))
        tau_nom = var.nominal_free(variables, settings.nominal)
        b_new = jnp.clip(b_new, tau_nom / jnp.exp(settings.hi[:nf]),
                         tau_nom / jnp.exp(settings.lo[:nf]))
        v_new = jnp.concatenate([var.from_beta(variables, b_new, settings.nominal),
                                 v[nf:] - eta * g[nf:]])
        return jnp.clip(v_new, settings.lo, settings.hi)

    def refresh(self, state, g, H, ok, settings) -> StepScale:
        return state

    def update(self, state, v, g, cost, v_new, cost_new, g_new, settings, cost0=0.0):
        """Keep a step that lowers the cost; otherwise halve the rate. A step below the
        tolerance stops: ``CONVERGED`` where it did not raise the cost (the rule's own test,
        no stationarity test; a zero step, with every variable pressing on a bound, ends
        here), ``NO_PROGRESS`` where it did (the rate shrank on rejected steps)."""
        accept = jnp.isfinite(cost_new) & (cost_new < cost)
        small = _max_abs(v_new - v) <= settings.tol
        held = jnp.isfinite(cost_new) & (cost_new <= cost)
        stop = jnp.where(small, jnp.where(held, int(Status.CONVERGED),
                                          int(Status.NO_PROGRESS)), RUNNING)
        return accept, StepScale(jnp.where(accept, state.scale, 0.5 * state.scale)), stop


class TrustRegion(NamedTuple):
    """State of :class:`QuasiNewton`: the inverse Hessian estimate and the trust radius."""

    Hinv: jnp.ndarray     # (nv, nv)
    radius: jnp.ndarray   # ()


@dataclass(frozen=True)
class QuasiNewton:
    """BFGS in log durations with a trust region on the step (inf norm)."""

    exact_hessian: bool = True
    inexact_inner: bool = True

    def init(self, g, H, ok, settings) -> TrustRegion:
        """The inverse exact Hessian where ``ok``, else a scaled identity whose first step
        is the trust radius."""
        nv = g.shape[0]
        gmax = jnp.maximum(jnp.max(jnp.abs(g)), 1e-12) if nv else jnp.asarray(1.0)
        r0 = settings.radius_max
        fallback = jnp.eye(nv) * (r0 / gmax)
        return TrustRegion(_inverse_or(H, ok, fallback), jnp.asarray(r0, jnp.float64))

    def refresh(self, state, g, H, ok, settings) -> TrustRegion:
        """The state with the inverse of ``H`` (a measured Hessian, where ``ok``) as its
        quasi-Newton matrix, the trust radius kept (the outer loop's finite-difference
        model, :mod:`~stiffopt.temporal.loop`)."""
        return TrustRegion(_inverse_or(H, ok, state.Hinv), state.radius)

    def propose(self, state, variables, v, g, settings):
        # the variables pressing on a bound stay there; the others take the Newton step of
        # the model restricted to them (projected_newton)
        dv = projected_newton(state.Hinv, g, outward(v, g, settings))
        dv = dv * jnp.minimum(1.0, state.radius / jnp.maximum(jnp.max(jnp.abs(dv)), 1e-300))
        return jnp.clip(v + dv, settings.lo, settings.hi)

    def update(self, state, v, g, cost, v_new, cost_new, g_new, settings, cost0=0.0):
        """Accept a step that lowers the cost; BFGS update of the inverse Hessian on an
        accepted step with positive curvature; the radius doubles (up to its maximum) on
        acceptance and shrinks to a quarter of the step on rejection. A step or a radius
        below the tolerance stops with ``CONVERGED`` where the timing is stationary
        (:func:`stationary`), else with ``NO_PROGRESS``.

        (Recomputing the exact Hessian at every outer step instead of updating BFGS took as
        many inner iterations and more time on the swing: the inexact inner solves far from
        the optimum blur it, and J*(tau) is far from quadratic there.)"""
        s = v_new - v
        step = _max_abs(s)
        accept = jnp.isfinite(cost_new) & (cost_new < cost)
        y = g_new - g
        sy = s @ y
        # positive curvature relative to |s| |y| (an absolute 1e-12 skipped the updates of a
        # cost scaled by 1e-4: another path, T* in the 5th digit; a review, session 36)
        curved = sy > BFGS_CURVATURE * jnp.sqrt((s @ s) * (y @ y))
        rho = 1.0 / jnp.where(curved, sy, 1.0)
        I = jnp.eye(s.shape[0])
        H_bfgs = (I - rho * jnp.outer(s, y)) @ state.Hinv @ (I - rho * jnp.outer(y, s)) \
            + rho * jnp.outer(s, s)
        Hinv = jnp.where(accept & curved, H_bfgs, state.Hinv)
        radius = jnp.where(accept, jnp.minimum(2.0 * state.radius, settings.radius_max),
                           0.25 * jnp.minimum(state.radius, step))
        # A step or radius below tol stops. It is CONVERGED only where the kept point is
        # stationary (:func:`stationary`: the full quasi-Newton step from it and its gradient
        # are small; the quasi-Newton matrix alone can be wrong where the first, exact
        # Hessian was taken far from the optimum and later steps never moved that
        # direction); otherwise the radius collapsed on rejected steps away from a
        # stationary timing (e.g. inner solves too inexact for the step) and the status says
        # NO_PROGRESS. Either way the result is re-solved at the full inner tolerance
        # (loop.final_solve).
        v_kept = jnp.where(accept, v_new, v)
        g_kept = jnp.where(accept, g_new, g)
        cost_kept = jnp.where(accept, cost_new, cost)
        small = (step <= settings.tol) | (radius <= settings.tol)
        stop = jnp.where(small, jnp.where(stationary(v_kept, g_kept, Hinv, cost_kept, settings,
                                                     cost0),
                                          int(Status.CONVERGED), int(Status.NO_PROGRESS)),
                         RUNNING)
        return accept, TrustRegion(Hinv, jnp.asarray(radius, jnp.float64)), stop


Update = (GradientStep, QuasiNewton)
"""The update rules (the types ``resolve`` returns one of)."""


def update_rule(method: str, exact_hessian: bool = True):
    """The rule of ``method`` (validated by :func:`~stiffopt.temporal.options.resolve`)."""
    if method == "gradient":
        return GradientStep()
    return QuasiNewton(exact_hessian=exact_hessian)
