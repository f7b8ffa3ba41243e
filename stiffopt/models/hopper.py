r"""Planar one-legged hopper with a VSA hip and leg (paper Sect. 6, eqs. 45-53).

Implemented from ``shared/models/hopper.md`` (its claims are re-checked in
``tests/test_hopper.py``). Conventions:

* ``q = [x, y, theta, phi, r]``: hip/COM position (x forward, y up), leg angle ``theta``
  counter-clockwise from the downward vertical (``theta > 0``: toe ahead of the hip), body
  pitch ``phi``, leg length ``r``. One 10-D state ``x = [q, dq]`` for both phases.
* Toe: ``x_foot = x + r sin(theta)``, ``y_foot = y - r cos(theta)``; ground at y = 0.
* VSA (eqs. 48-49): ``tau_hip = u1 - u3 (phi - theta)`` on the body (reaction on the leg),
  ``tau_leg = u2 - u4 (r - r0)`` along the leg. Bounds ``u_min = [-100, -100, 10, 2000]``,
  ``u_max = [100, 100, 150, 25000]`` (N m, N, N m/rad, N/m).
* Flight (eq. 45): ballistic COM, ``r = r0`` locked (``u2``, ``u4`` have no effect).
  Stance (eq. 46): toe pinned; the translational rows follow from the kinematics.
* Touch-down (eq. 50): ``dq+ = Lambda(theta) dq-``, the massless-toe plastic impact; it
  conserves angular momentum about the contact point and loses ``m_eff mu^2 / 2`` with
  :math:`\mu` of eq. 53. Lift-off: ``dr <- 0`` at ``r = r0``, no energy change.
* ``g = 9.81`` m/s^2 (the paper gives none).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

U_MIN = np.array([-100.0, -100.0, 10.0, 2000.0])
U_MAX = np.array([100.0, 100.0, 150.0, 25000.0])


class HopperParams(NamedTuple):
    """Parameters of Sect. 6.1 (Ahmadi & Buehler 1997)."""

    M: float = 11.0
    Jb: float = 2.5
    Jl: float = 0.25
    r0: float = 0.7
    g: float = 9.81


def check_params(p: HopperParams, name: str = "hop") -> HopperParams:
    """``p`` if physical (every field a finite number > 0), else a ValueError naming it."""
    from ..checks import positive_fields
    positive_fields(p, p._fields, name)
    return p


def hip_torque(x, u):
    return u[0] - u[2] * (x[3] - x[2])


def leg_force(x, u, p: HopperParams):
    return u[1] - u[3] * (x[4] - p.r0)


def flight_dynamics(x, u, p: HopperParams, fx=0.0):
    """Eq. 45 in the 10-D state; ``fx`` is an external horizontal force on the body [N]."""
    tau = hip_torque(x, u)
    acc = jnp.array([fx / p.M, -p.g, -tau / p.Jl, tau / p.Jb, 0.0])
    return jnp.concatenate([x[5:], acc])


def stance_dynamics(x, u, p: HopperParams, fx=0.0):
    """Eq. 46 (toe pinned) in the 10-D state, with an optional horizontal force ``fx``."""
    th, r = x[2], x[4]
    dth, dr = x[7], x[9]
    tau, f = hip_torque(x, u), leg_force(x, u, p)
    s, c = jnp.sin(th), jnp.cos(th)
    ddth = (-tau + p.M * p.g * r * s - 2 * p.M * r * dr * dth - r * c * fx) / (p.Jl + p.M * r * r)
    ddph = tau / p.Jb
    ddr = (f + p.M * r * dth ** 2 - p.M * p.g * c - s * fx) / p.M
    ddx = -ddr * s - 2 * dr * dth * c - r * ddth * c + r * dth ** 2 * s
    ddy = ddr * c - 2 * dr * dth * s - r * ddth * s - r * dth ** 2 * c
    return jnp.concatenate([x[5:], jnp.array([ddx, ddy, ddth, ddph, ddr])])


def foot(x):
    """``(x_foot, y_foot)`` of the toe."""
    return jnp.array([x[0] + x[4] * jnp.sin(x[2]), x[1] - x[4] * jnp.cos(x[2])])


def mu(x, p: HopperParams):
    """Energy dissipation coefficient (eq. 53): tangential toe velocity before impact."""
    return x[5] * jnp.cos(x[2]) + x[6] * jnp.sin(x[2]) + p.r0 * x[7]


def impact_matrix(theta, p: HopperParams):
    """:math:`\\Lambda(\\theta)` of eq. 50 (``hopper.md`` Sect. 2)."""
    D = p.Jl + p.M * p.r0 ** 2
    a, b = p.M * p.r0 / D, p.Jl / D
    s, c = jnp.sin(theta), jnp.cos(theta)
    return jnp.array([[1 - b * c * c, -b * c * s, -b * c * p.r0, 0.0, 0.0],
                      [-b * s * c, 1 - b * s * s, -b * s * p.r0, 0.0, 0.0],
                      [-a * c, -a * s, 1 - a * p.r0, 0.0, 0.0],
                      [0.0, 0.0, 0.0, 1.0, 0.0],
                      [-s, c, 0.0, 0.0, 0.0]])


def effective_mass(p: HopperParams):
    """``m_eff = M Jl / (Jl + M r0^2)``: energy lost at impact is ``m_eff mu^2 / 2``."""
    return p.M * p.Jl / (p.Jl + p.M * p.r0 ** 2)


def touchdown_reset(x, p: HopperParams):
    """Eq. 50: ``x+ = [q; Lambda(q) dq]``."""
    return jnp.concatenate([x[:5], impact_matrix(x[2], p) @ x[5:]])


def liftoff_reset(x):
    """Lift-off: ``dr <- 0`` (``r = r0`` at the event)."""
    return x.at[9].set(0.0)


def energy(x, p: HopperParams, u=None, phase="flight"):
    """Kinetic + gravitational (+ spring energies of the passive VSA, if ``u`` given) [J]."""
    kin = 0.5 * p.M * (x[5] ** 2 + x[6] ** 2) + 0.5 * p.Jl * x[7] ** 2 + 0.5 * p.Jb * x[8] ** 2
    E = kin + p.M * p.g * x[1]
    if u is not None:
        E = E + 0.5 * u[2] * (x[3] - x[2]) ** 2
        if phase == "stance":
            E = E + 0.5 * u[3] * (x[4] - p.r0) ** 2
    return E


def contact_angular_momentum(x, p: HopperParams):
    """Angular momentum about the contact point (conserved by the impact)."""
    return p.Jb * x[8] + p.Jl * x[7] - p.M * p.r0 * (x[5] * jnp.cos(x[2]) + x[6] * jnp.sin(x[2]))


def touchdown_guard(x, p: HopperParams):
    return x[1] - p.r0 * jnp.cos(x[2])


def liftoff_guard(x, p: HopperParams):
    return x[4] - p.r0


def push_acceleration(x, fx, phase, p: HopperParams = HopperParams()):
    """State-derivative increment of a horizontal push ``fx`` [N] (numpy, for simulation)."""
    z = np.zeros(10)
    if phase == 0:
        z[5] = fx / p.M
        return z
    th, r = x[2], x[4]
    s, c = np.sin(th), np.cos(th)
    dth = -r * c * fx / (p.Jl + p.M * r * r)
    dr = -s * fx / p.M
    z[7], z[9] = dth, dr
    z[5] = -dr * s - r * dth * c
    z[6] = dr * c - r * dth * s
    return z


def liftoff_state(xd0, theta0, yd0, phi0, phid0, p: HopperParams = HopperParams()):
    """Lift-off state with ``mu = 0`` (``hopper.md`` Sect. 5.2, step 1)."""
    thd = -(xd0 * np.cos(theta0) + yd0 * np.sin(theta0)) / p.r0
    return np.array([0.0, p.r0 * np.cos(theta0), theta0, phi0, p.r0, xd0, yd0, thd, phid0, 0.0])
