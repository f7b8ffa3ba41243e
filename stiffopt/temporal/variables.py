r"""The outer variables of Algorithm 1: durations and free parameters as one vector.

Inside the loop there is one representation, ``v``: the logarithms of the free phase
durations, :math:`s_j = \log\tau_j`, then the free scalar parameters. :func:`pack` makes it
from a :class:`~stiffopt.ProblemData`, :func:`unpack` writes it back (every function that
needs durations from ``v`` goes through it). The paper's scaling factors (eq. 29) are a view
of ``v``: :math:`\beta_j = \tau_j^{nom}/\tau_j = \tau_j^{nom} e^{-s_j}` (:func:`beta`); the
gradient step of eq. 30 moves :math:`\beta` and maps back with :func:`from_beta`.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from ..hybrid import ProblemData


class OuterVariables(NamedTuple):
    """Which numbers of the problem the outer loop optimizes (static, hashable).

    Attributes:
        free_idx: indices of the free phase durations.
        param_names: names of the free scalar entries of a dict ``params``.
    """

    free_idx: tuple
    param_names: tuple

    @property
    def num_durations(self) -> int:
        return len(self.free_idx)


def pack(variables: OuterVariables, data: ProblemData):
    """``v``: ``(nv,)`` log free durations, then free parameters."""
    parts = [jnp.log(data.durations[jnp.asarray(variables.free_idx)])] \
        if variables.free_idx else []
    if variables.param_names:
        parts.append(jnp.stack([jnp.asarray(data.params[nm], dtype=jnp.float64)
                                for nm in variables.param_names]))
    return jnp.concatenate(parts) if parts else jnp.zeros((0,))


def unpack(variables: OuterVariables, v, data: ProblemData) -> ProblemData:
    """``data`` with the durations and parameters of ``v`` (inverse of :func:`pack`)."""
    nf = variables.num_durations
    d = data.durations
    if nf:
        d = d.at[jnp.asarray(variables.free_idx)].set(jnp.exp(v[:nf]))
    p = data.params
    if variables.param_names:
        p = dict(p)
        for i, name in enumerate(variables.param_names):
            p[name] = v[nf + i]
    return data._replace(durations=d, params=p)


def nominal_free(variables: OuterVariables, nominal):
    """``(nf,)`` nominal durations of the free phases."""
    return nominal[jnp.asarray(variables.free_idx)] if variables.free_idx else nominal[:0]


def beta(variables: OuterVariables, v, nominal):
    """Scaling factors of the free phases, :math:`\\beta_j = \\tau^{nom}_j / \\tau_j` (eq. 29)."""
    return nominal_free(variables, nominal) / jnp.exp(v[:variables.num_durations])


def from_beta(variables: OuterVariables, b, nominal):
    """Log durations :math:`\\log(\\tau^{nom}_j / \\beta_j)` of scaling factors ``b``."""
    return jnp.log(nominal_free(variables, nominal) / b)


def with_floats(params, names):
    """``params`` with the free entries as float64 arrays (one signature for every value)."""
    if not names:
        return params
    p = dict(params)
    for nm in names:
        p[nm] = jnp.asarray(p[nm], dtype=jnp.float64)
    return p
