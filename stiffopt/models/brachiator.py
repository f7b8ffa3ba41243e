r"""Two-link brachiating robot with a MACCEPA elbow (paper Sect. 4.1 and 5.1, Table 1).

Conventions (the paper states none; these are the ones consistent with its handhold map,
eqs. 42-43):
    * The bar held by the pivot hand is the origin; x forward, y up; metres, seconds, rad.
    * ``q1`` is the absolute angle of link 1 (pivot to elbow) from the downward vertical,
      counter-clockwise positive; ``q2`` is the angle of link 2 relative to link 1
      (0 = straight arm). Only the elbow is actuated (eq. 33).
    * State ``x = [q1, q2, dq1, dq2, qm1, qm2, dqm1, dqm2]`` (eq. 6); controls
      ``u = [u1, u2]`` are the servo position commands (eq. 37).
    * Gripper ``r = l1 [sin q1, -cos q1] + l2 [sin(q1+q2), -cos(q1+q2)]``;
      ``y = [r, dr/dt]`` (eq. 38).
    * Inertias ``I_i`` are about each link's centre of mass; ``lc_i`` is measured from the
      link's proximal joint (pivot for link 1, elbow for link 2). Viscous friction
      ``d1`` acts at the pivot, ``d2`` at the elbow.
    * Initial posture (Sect. 4.3): holding both bars ``d_start`` apart at rest, the free
      gripper at ``(-d_start, 0)``, the elbow below the bars. The servo starts at
      ``qm1(0) = clip(q2(0), -pi/2, pi/2)`` (q2(0) is about -2.19 rad, outside the servo
      range), ``qm2(0) = 0`` (for fixed stiffness: ``qm2(0) = u2``), servo velocities 0.

The flipped robot (hand 2 holding, Sect. 5.1) is the same formula with the links'
roles swapped: :func:`flipped`.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import maccepa
from ..linalg import solve_spd


class BrachiatorParams(NamedTuple):
    """Rigid-body parameters of Table 1 (SI units)."""

    m1: float = 1.390
    m2: float = 0.527
    I1: float = 0.0297
    I2: float = 0.0104
    l1: float = 0.46
    l2: float = 0.46
    lc1: float = 0.362
    lc2: float = 0.233
    d1: float = 0.03
    d2: float = 0.035
    g: float = 9.81


def check_params(p: BrachiatorParams, name: str = "robot") -> BrachiatorParams:
    """``p`` if physical, else a ValueError naming the field: finite masses, inertias,
    lengths and gravity > 0, centres of mass within their links, damping >= 0."""
    from ..checks import positive_fields
    positive_fields(p, ("m1", "m2", "I1", "I2", "l1", "l2", "lc1", "lc2", "g"), name)
    positive_fields(p, ("d1", "d2"), name, zero_ok=True)
    for i in (1, 2):
        if float(getattr(p, f"lc{i}")) > float(getattr(p, f"l{i}")):
            raise ValueError(f"{name}.lc{i}: expected <= {name}.l{i} = {getattr(p, f'l{i}')}, "
                             f"received {getattr(p, f'lc{i}')}")
    return p


def flipped(p: BrachiatorParams) -> BrachiatorParams:
    """Parameters of the flipped configuration (subsystem i = 2 of Sect. 5.1).

    Link 1 becomes the old link 2 hanging from the old gripper, so its centre of mass is
    ``l2 - lc2`` from the new pivot; link 2 becomes the old link 1, its centre of mass
    ``l1 - lc1`` from the elbow. Friction stays with the joints (pivot, elbow).
    """
    return BrachiatorParams(m1=p.m2, m2=p.m1, I1=p.I2, I2=p.I1, l1=p.l2, l2=p.l1,
                            lc1=p.l2 - p.lc2, lc2=p.l1 - p.lc1, d1=p.d1, d2=p.d2, g=p.g)


def mass_matrix(q, p: BrachiatorParams):
    c2 = jnp.cos(q[1])
    m22 = p.I2 + p.m2 * p.lc2 ** 2
    m12 = m22 + p.m2 * p.l1 * p.lc2 * c2
    m11 = p.I1 + p.m1 * p.lc1 ** 2 + p.I2 + p.m2 * (p.l1 ** 2 + p.lc2 ** 2 + 2 * p.l1 * p.lc2 * c2)
    return jnp.array([[m11, m12], [m12, m22]])


def coriolis_times_qdot(q, dq, p: BrachiatorParams):
    h = p.m2 * p.l1 * p.lc2 * jnp.sin(q[1])
    return jnp.array([-h * (2 * dq[0] * dq[1] + dq[1] ** 2), h * dq[0] ** 2])


def gravity(q, p: BrachiatorParams):
    s1, s12 = jnp.sin(q[0]), jnp.sin(q[0] + q[1])
    return p.g * jnp.array([(p.m1 * p.lc1 + p.m2 * p.l1) * s1 + p.m2 * p.lc2 * s12,
                            p.m2 * p.lc2 * s12])


def energy(x, p: BrachiatorParams):
    """Kinetic plus potential energy of the links [J] (servos excluded)."""
    q, dq = x[:2], x[2:4]
    kin = 0.5 * dq @ mass_matrix(q, p) @ dq
    pot = -p.g * ((p.m1 * p.lc1 + p.m2 * p.l1) * jnp.cos(q[0])
                  + p.m2 * p.lc2 * jnp.cos(q[0] + q[1]))
    return kin + pot


def elbow_torque(x, a: maccepa.MaccepaParams):
    return maccepa.joint_torque(x[1], x[4], x[5], a)


def spring_tension(x, a: maccepa.MaccepaParams):
    return maccepa.spring_tension(x[1], x[4], x[5], a)


def dynamics(x, u, p: BrachiatorParams, a: maccepa.MaccepaParams):
    """Continuous dynamics (eqs. 6, 33, 37): ``(8,)`` state derivative."""
    q, dq, qm, dqm = x[:2], x[2:4], x[4:6], x[6:8]
    tau = jnp.array([0.0, elbow_torque(x, a)])
    rhs = tau - coriolis_times_qdot(q, dq, p) - gravity(q, p) - jnp.array([p.d1, p.d2]) * dq
    ddq = solve_spd(mass_matrix(q, p), rhs)
    return jnp.concatenate([dq, ddq, dqm, maccepa.servo_acceleration(qm, dqm, u, a)])


def gripper(x, p: BrachiatorParams):
    """``y = [r_x, r_y, dr_x, dr_y]``: gripper position and velocity (eq. 38)."""
    q1, q12 = x[0], x[0] + x[1]
    dq1, dq12 = x[2], x[2] + x[3]
    r = jnp.array([p.l1 * jnp.sin(q1) + p.l2 * jnp.sin(q12),
                   -p.l1 * jnp.cos(q1) - p.l2 * jnp.cos(q12)])
    dr = jnp.array([p.l1 * jnp.cos(q1) * dq1 + p.l2 * jnp.cos(q12) * dq12,
                    p.l1 * jnp.sin(q1) * dq1 + p.l2 * jnp.sin(q12) * dq12])
    return jnp.concatenate([r, dr])


def elbow(x, p: BrachiatorParams):
    return jnp.array([p.l1 * jnp.sin(x[0]), -p.l1 * jnp.cos(x[0])])


def hanging_posture(d: float, p: BrachiatorParams = BrachiatorParams()):
    """``(q1, q2)`` holding the bar at the origin and the bar at ``(-d, 0)``, elbow below."""
    if not (0 < d < p.l1 + p.l2) or d <= abs(p.l1 - p.l2):
        raise ValueError(f"d: expected a bar distance in ({abs(p.l1 - p.l2)}, {p.l1 + p.l2}) m, "
                         f"received {d}")
    ex = (p.l2 ** 2 - p.l1 ** 2 - d ** 2) / (2 * d)
    ey = -np.sqrt(p.l1 ** 2 - ex ** 2)
    q1 = np.arctan2(ex, -ey)
    a2 = np.arctan2(-d - ex, ey)  # link-2 direction (sin a2, -cos a2) = (g - e)/l2
    q2 = (a2 - q1 + np.pi) % (2 * np.pi) - np.pi
    return q1, q2


def initial_state(d_start: float, p: BrachiatorParams = BrachiatorParams(),
                  a: maccepa.MaccepaParams = maccepa.MaccepaParams(), qm2: float = 0.0):
    """``(8,)`` initial state of a swing from the bar at ``(-d_start, 0)`` (see module doc)."""
    q1, q2 = hanging_posture(d_start, p)
    qm1 = float(np.clip(q2, a.u1_min, a.u1_max))
    return np.array([q1, q2, 0.0, 0.0, qm1, qm2, 0.0, 0.0])


def handhold_reset(x):
    r"""Affine handhold map :math:`x^+ = \Gamma x^- + \gamma` (eqs. 42-43).

    The new pivot is the old gripper, joint velocities reset to zero, and the
    equilibrium-position servo changes sign.
    """
    return jnp.array([x[0] + x[1] - jnp.pi, -x[1], 0.0, 0.0, -x[4], x[5], -x[6], x[7]])


HANDHOLD_GAMMA = np.diag([1.0, -1.0, 0, 0, -1.0, 1.0, -1.0, 1.0])
HANDHOLD_GAMMA[0, 1] = 1.0
"""Gamma of eq. 43 (for tests)."""
