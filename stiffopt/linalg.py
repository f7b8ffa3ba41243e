r"""Small dense linear algebra for the inside of ``lax.scan`` (one DDP node, one dynamics call).

At robot sizes (n <= ~30 states, m <= ~10 controls) the cost of a compiled scan step on CPU is
the number of separate kernels it launches, not the arithmetic: every ``dot`` and every
LAPACK call (``jnp.linalg.solve``, ``cholesky``) is a library call of its own. The helpers
here write the same operations as elementwise arithmetic that XLA fuses into a few loops:
:func:`mm` (matrix products), :func:`cholesky` and :func:`cholesky_solve` (unrolled
factorization and substitutions) and :func:`solve_spd` (a symmetric positive definite solve,
for mass matrices). With them one backward-pass node of the brachiation problem costs about
4 us instead of 16 us (``benchmarks/iteration_profile.py``).
"""
from __future__ import annotations

import jax.numpy as jnp

_SMALL = 1 << 14  # largest a.size * b.shape[-1] multiplied elementwise instead of by dot


def mm(a, b):
    """``a @ b`` for the small matrices of a DDP step, as a fused multiply-and-sum.

    Inside ``lax.scan`` on CPU every ``dot`` is a separate library call whose overhead
    dominates at robot sizes (n <= ~30); the broadcast product fuses with its neighbours
    into a few loops. Larger operands use ``jnp.matmul``.
    """
    if a.ndim > 2 or b.ndim > 2 or a.size * b.shape[-1] > _SMALL:
        return a @ b
    if a.ndim == 1:
        return jnp.sum(a[:, None] * b, axis=0) if b.ndim == 2 else jnp.sum(a * b)
    if b.ndim == 1:
        return jnp.sum(a * b[None, :], axis=1)
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def cholesky(H):
    """Cholesky factor of a small ``(m, m)`` matrix, unrolled (NaN if not positive definite).

    For the control dimensions of robots (m <= ~10) this is much faster inside
    ``lax.scan`` on CPU than a LAPACK call per step.
    """
    m = H.shape[0]
    Lc = [[None] * m for _ in range(m)]
    for i in range(m):
        for j in range(i + 1):
            s = H[i, j] - sum((Lc[i][k] * Lc[j][k] for k in range(j)), start=0.0)
            if i == j:
                Lc[i][j] = jnp.sqrt(jnp.where(s > 0, s, jnp.nan))
            else:
                Lc[i][j] = s / Lc[j][j]
    zero = jnp.zeros((), H.dtype)
    return jnp.stack([jnp.stack([Lc[i][j] if j <= i else zero for j in range(m)])
                      for i in range(m)])


def cholesky_solve(Lc, rhs):
    """Solve ``(Lc Lc^T) z = rhs`` by unrolled substitutions; rhs ``(m,)`` or ``(m, k)``."""
    m = Lc.shape[0]
    y = [None] * m
    for i in range(m):
        y[i] = (rhs[i] - sum((Lc[i, k] * y[k] for k in range(i)), start=0.0)) / Lc[i, i]
    z = [None] * m
    for i in reversed(range(m)):
        z[i] = (y[i] - sum((Lc[k, i] * z[k] for k in range(i + 1, m)), start=0.0)) / Lc[i, i]
    return jnp.stack(z)


def solve_spd(M, b):
    """``M^{-1} b`` for a small symmetric positive definite ``M`` (e.g. a mass matrix).

    Falls back to ``jnp.linalg.solve`` above 12 x 12, where unrolling stops paying.
    """
    if M.shape[0] > 12:
        return jnp.linalg.solve(M, b)
    return cholesky_solve(cholesky(M), b)
