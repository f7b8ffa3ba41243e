r"""The outer variables of Algorithm 1: durations and free parameters as one vector.

Inside the loop there is one representation, ``v``: the logarithms of the free phase
durations, :math:`s_j = \log\tau_j`, then the free scalar parameters. :func:`pack` makes it
from a :class:`~stiffopt.ProblemData`, :func:`unpack` writes it back (every function that
needs durations or parameters from ``v`` goes through it, so every derivative the outer loop
takes, :math:`dJ^*/dv` and its Hessian, includes the parameters' effect on dynamics and cost).

A free parameter is named by a path into the (nested) ``params``: ``"u2"`` is the entry of
the dict, ``"act.kappa"`` the field ``kappa`` of the NamedTuple (or dict) ``params["act"]``.
Parameters listed in ``OuterVariables.log_names`` are packed as :math:`\log\theta`, like
the durations, so that one trust radius (a relative change) suits numbers of very different
size (a spring constant of 771 N/m beside a lever of 0.03 m); the others as their value
(e.g. a command that may sit at 0). The paper's scaling factors (eq. 29) are a view
of ``v``: :math:`\beta_j = \tau_j^{nom}/\tau_j = \tau_j^{nom} e^{-s_j}` (:func:`beta`); the
gradient step of eq. 30 moves :math:`\beta` and maps back with :func:`from_beta`.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..hybrid import ProblemData


class OuterVariables(NamedTuple):
    """Which numbers of the problem the outer loop optimizes (static, hashable).

    Attributes:
        free_idx: indices of the free phase durations.
        param_names: paths of the free scalar parameters (``"u2"``, ``"act.kappa"``).
        log_names: those of ``param_names`` packed as their logarithm (positive numbers).
    """

    free_idx: tuple
    param_names: tuple
    log_names: tuple = ()

    @property
    def num_durations(self) -> int:
        return len(self.free_idx)


def get_param(params, path: str):
    """The entry of ``params`` at ``path`` (``"u2"``, ``"act.kappa"``)."""
    node = params
    for key in path.split("."):
        node = node[key] if isinstance(node, dict) else getattr(node, key)
    return node


def set_param(params, path: str, value):
    """A copy of ``params`` with the entry at ``path`` replaced (dicts copied, NamedTuples
    ``_replace``-d; the other entries shared)."""
    key, _, rest = path.partition(".")
    if isinstance(params, dict):
        new = dict(params)
        new[key] = set_param(params[key], rest, value) if rest else value
        return new
    return params._replace(**{key: set_param(getattr(params, key), rest, value)
                              if rest else value})


def has_param(params, path: str) -> bool:
    """Whether ``path`` names an entry of ``params``."""
    try:
        get_param(params, path)
    except (KeyError, AttributeError, TypeError):
        return False
    return True


def pack(variables: OuterVariables, data: ProblemData):
    """``v``: ``(nv,)`` log free durations, then the free parameters (their logarithm for
    ``log_names``)."""
    parts = [jnp.log(data.durations[jnp.asarray(variables.free_idx)])] \
        if variables.free_idx else []
    if variables.param_names:
        vals = []
        for nm in variables.param_names:
            x = jnp.asarray(get_param(data.params, nm), dtype=jnp.float64)
            vals.append(jnp.log(x) if nm in variables.log_names else x)
        parts.append(jnp.stack(vals))
    return jnp.concatenate(parts) if parts else jnp.zeros((0,))


def unpack(variables: OuterVariables, v, data: ProblemData) -> ProblemData:
    """``data`` with the durations and parameters of ``v`` (inverse of :func:`pack`)."""
    nf = variables.num_durations
    d = data.durations
    if nf:
        d = d.at[jnp.asarray(variables.free_idx)].set(jnp.exp(v[:nf]))
    p = data.params
    for i, name in enumerate(variables.param_names):
        x = v[nf + i]
        p = set_param(p, name, jnp.exp(x) if name in variables.log_names else x)
    return data._replace(durations=d, params=p)


jit_unpack = jax.jit(unpack, static_argnums=0)
""":func:`unpack` as one compiled call, for callers outside traced code (eagerly its
scatter and exponentials were a dozen dispatches)."""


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
    p = params
    for nm in names:
        p = set_param(p, nm, jnp.asarray(get_param(p, nm), dtype=jnp.float64))
    return p
