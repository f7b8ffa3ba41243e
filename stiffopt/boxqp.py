r"""Box-constrained quadratic program of control-limited DDP (Tassa, Mansard & Todorov 2014).

Solves

.. math::
    \min_{\delta u}\ \tfrac12 \delta u^T H \delta u + g^T \delta u
    \quad \text{s.t.} \quad lo \le \delta u \le hi

by projected Newton with an Armijo line search along the projection arc, with a bounded
number of iterations (so it runs inside ``lax.scan`` and ``vmap``). The free set at the
solution gives the feedback gains of the clamped problem: rows of clamped controls are 0.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .linalg import cholesky, cholesky_solve, mm

_STEPS = 0.5 ** jnp.arange(12)  # line-search ladder along the projection arc


class BoxQPSolution(NamedTuple):
    """Attributes:
        x: ``(m,)`` minimizer.
        free: ``(m,)`` bool, controls not clamped at a bound.
    """

    x: jnp.ndarray
    free: jnp.ndarray


def masked_inverse_apply(H, free, rhs):
    """Solve ``H_ff z_f = rhs_f`` on the free set (zeros on clamped rows).

    Args:
        H: ``(m, m)``; free: ``(m,)`` bool; rhs: ``(m,)`` or ``(m, k)``.
    """
    f = free.astype(H.dtype)
    Hm = H * jnp.outer(f, f) + jnp.diag(1.0 - f)
    r = rhs * (f if rhs.ndim == 1 else f[:, None])
    z = cholesky_solve(cholesky(Hm), r)
    return z * (f if rhs.ndim == 1 else f[:, None])


def box_qp(H, g, lo, hi, x0, iterations: int = 20) -> BoxQPSolution:
    """Projected-Newton solution of the box QP (``H`` must be positive definite).

    The unconstrained minimizer is returned at once when it lies in the box; otherwise
    projected-Newton iterations run from ``x0`` until the iterate stops changing (at most
    ``iterations``). ``H`` must be positive definite (the backward pass replaces an
    indefinite one).

    Known limit (measured, docs/findings.md "Session 33"): the line search along the
    projection arc halves the step 12 times. Where ``H`` is ill-conditioned (as at ``mu =
    0``) the Newton step can be some 2000 times the box; no trial then lowers the QP's cost,
    and the warm start is returned as the minimizer: against every active set, 0 / 1 / 6 /
    29 of 400 random QPs (m = 2-4) for smallest eigenvalues 1e-1 / 1e-2 / 1e-3 / 1e-4 of
    the largest 100. A ladder down to 2^-39 solves all of them, but it moved the paper's
    multi-swing fixed-time multi-phase solve from J 47.867 ``CONVERGED`` to 68.13 at its
    1500-iteration cap (another path of that non-convex solve), so it is not the default;
    an exact QP (every active set, m <= 4) sends the multi-swing's chain to the same worse
    valley (``docs/solver_s33/boxqp_exact.patch``).

    Args:
        H: ``(m, m)``; g: ``(m,)``; lo, hi: ``(m,)`` bounds (may be infinite);
        x0: ``(m,)`` warm start (clamped into the box first).
    """
    def f(x):
        return 0.5 * mm(x, mm(H, x)) + mm(g, x)

    def clamped_set(x, grad):
        return ((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0))

    def body(c):
        i, x, _ = c
        grad = g + mm(H, x)
        free = ~clamped_set(x, grad)
        dx = -masked_inverse_apply(H, free, grad)
        cands = jnp.clip(x[None, :] + _STEPS[:, None] * dx[None, :], lo, hi)
        fc = jax.vmap(f)(cands)
        decrease = fc - f(x) <= 1e-8 * jnp.sum(grad[None, :] * (cands - x[None, :]), axis=1)
        xn = jnp.where(jnp.any(decrease), cands[jnp.argmax(decrease)], x)
        moved = jnp.max(jnp.abs(xn - x)) > 1e-13 * (1.0 + jnp.max(jnp.abs(x)))
        return i + 1, xn, moved

    def constrained(_):
        _, x, _ = jax.lax.while_loop(lambda c: (c[0] < iterations) & c[2], body,
                                     (0, jnp.clip(x0, lo, hi), True))
        return x

    x_free = -cholesky_solve(cholesky(H), g)
    inside = jnp.all((x_free >= lo) & (x_free <= hi))
    x = jax.lax.cond(inside, lambda _: x_free, constrained, None)
    free = ~clamped_set(x, g + mm(H, x))
    return BoxQPSolution(x, free)
