r"""MACCEPA variable stiffness actuator with servo dynamics (paper eqs. 34-37, 40).

Conventions: ``q`` is the joint angle (for the brachiator, the elbow angle :math:`q_2`),
``qm1`` the equilibrium-position servo and ``qm2`` the pre-tension servo (drum), all in
rad. Torque in N m, spring tension in N, stiffness in N m/rad.

.. math::
    \gamma = \sqrt{B^2 + C^2 - 2BC\cos(q_{m1} - q)},\quad
    F = \kappa(\gamma + r_d q_{m2} - (C - B)),\quad
    \tau = \frac{BC\sin(q_{m1} - q)}{\gamma} F,\quad k = -\frac{\partial\tau}{\partial q}.

The stiffness is obtained by autodiff of eq. 34 (never by hand). The servos are the
critically damped second-order systems of eq. 37,
:math:`\ddot q_m + 2\alpha\dot q_m + \alpha^2 q_m = \alpha^2 u`.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class MaccepaParams(NamedTuple):
    """MACCEPA and servo parameters (paper Sect. 4.1).

    Attributes:
        kappa: spring constant [N/m]; B: lever length [m]; C: pin displacement [m];
        rd: drum radius [m]; alpha1, alpha2: servo bandwidths [1/s];
        u_min, u_max: command ranges of the two servos [rad].
    """

    kappa: float = 771.0
    B: float = 0.03
    C: float = 0.125
    rd: float = 0.01
    alpha1: float = 20.0
    alpha2: float = 25.0
    u1_min: float = -np.pi / 2
    u1_max: float = np.pi / 2
    u2_min: float = 0.0
    u2_max: float = np.pi / 2


def check_params(p: MaccepaParams, name: str = "act") -> MaccepaParams:
    """``p`` if physical, else a ValueError naming the field: a finite spring constant,
    lever, pin displacement, drum radius and servo bandwidths > 0, ``C > B`` (a positive
    spring rest length), command ranges with min < max."""
    from ..checks import positive_fields
    positive_fields(p, ("kappa", "B", "C", "rd", "alpha1", "alpha2"), name)
    if not float(p.C) > float(p.B):
        raise ValueError(f"{name}.C: expected > {name}.B = {p.B} (spring rest length C - B "
                         f"must be positive), received {p.C}")
    for i in (1, 2):
        lo, hi = float(getattr(p, f"u{i}_min")), float(getattr(p, f"u{i}_max"))
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"{name}.u{i}_min / u{i}_max: expected finite with min < max, "
                             f"received {lo} / {hi}")
    return p


def spring_length_gamma(q, qm1, p: MaccepaParams):
    """:math:`\\gamma`, the distance between lever tip and pin [m]."""
    return jnp.sqrt(p.B ** 2 + p.C ** 2 - 2.0 * p.B * p.C * jnp.cos(qm1 - q))


def spring_tension(q, qm1, qm2, p: MaccepaParams):
    """Spring tension F (eq. 35) [N]."""
    return p.kappa * (spring_length_gamma(q, qm1, p) + p.rd * qm2 - (p.C - p.B))


def joint_torque(q, qm1, qm2, p: MaccepaParams):
    """Joint torque tau (eq. 34) [N m]."""
    gam = spring_length_gamma(q, qm1, p)
    return p.B * p.C * jnp.sin(qm1 - q) / gam * spring_tension(q, qm1, qm2, p)


def joint_stiffness(q, qm1, qm2, p: MaccepaParams):
    """Joint stiffness k = -d tau / d q (eq. 36), by autodiff [N m/rad]."""
    return -jax.grad(joint_torque, argnums=0)(q, qm1, qm2, p)


def linearized_stiffness(F, p: MaccepaParams):
    """Small-deflection stiffness, eq. 40 corrected: :math:`k \\approx BC\\,F/(C - B)`.

    Linearizing eq. 34 about :math:`q_{m1} = q` gives :math:`k = F/\\gamma'_0` with the
    paper's own :math:`\\gamma' = \\gamma/BC` (eq. 39), i.e. :math:`BC\\,F/(C-B)`. Eq. 40 as
    printed, :math:`F/\\sqrt{B^2+C^2-2BC}`, lacks the factor :math:`BC` (0.00375 m^2 here);
    ``tests/test_models.py`` checks the corrected form against the exact stiffness.
    """
    return p.B * p.C * F / jnp.sqrt(p.B ** 2 + p.C ** 2 - 2 * p.B * p.C)


def servo_acceleration(qm, dqm, u, p: MaccepaParams):
    """Servo dynamics (eq. 37): ``(2,)`` motor accelerations."""
    a = jnp.array([p.alpha1, p.alpha2])
    return a ** 2 * (u - qm) - 2.0 * a * dqm


def bounds(p: MaccepaParams):
    """Command bounds ``(u_min, u_max)``, each ``(2,)``."""
    return np.array([p.u1_min, p.u2_min]), np.array([p.u1_max, p.u2_max])
