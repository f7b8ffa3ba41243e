r"""Brachiation problems of the paper (Sects. 4.3, 4.4): one swing between two bars.

Task (eq. 38): reach the bar at :math:`r^* = (d_{target}, 0)` with zero gripper velocity at
:math:`T`, with :math:`Q_T = \mathrm{diag}(10^4, 10^4, 10, 10)`, :math:`R_1 =
\mathrm{diag}(10^{-4}, 10^{-4})`, :math:`R_2 = 0.01` on the squared spring tension.

Discretization (our choice; the paper gives none): classical RK4 with N = 400 steps for
the ~0.8 s swing (dt ~ 2 ms). The study in ``docs/discretization.md`` shows explicit Euler
at this N gives a discrete optimum whose commands, replayed on the continuous robot,
miss the bar by centimetres, while RK4 at N = 400 replays to within a millimetre and the
discrete cost matches the replayed one to well under 1 %.

Initial guess: ``u = [0, 0]`` (equilibrium servo at the straight elbow, spring relaxed);
nominal duration 0.8 s. Solver settings: control-space regularization with
``mu_min = 1e-3``, ``mu_init = 1e-2`` (tuned as absolute numbers: the control cost per step,
``2 R_1 dt ~ 4e-7``, is far below Tassa's ``mu_min = 1e-6`` scale, and the larger floor cut
the iterations by a third; they are now read in units of :math:`Q_{uu}`'s curvature (the
library's scale-free rule; ``mu_min`` is its default), which gives the same T* and J* in 84
inner iterations (the previous version, with absolute ones: 51), and ``CONVERGED`` where the
absolute ones with this version's outer loop end ``NO_PROGRESS``).

Fixed stiffness (Sect. 4.4): ``u2`` is one constant optimized together with ``u1(t)`` and
``T`` by the outer loop of Algorithm 1 (its gradient is exact by the same envelope
argument as the durations'); the pre-tension servo starts at ``qm2(0) = u2``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..hybrid import HybridProblem, Phase
from ..ilqr import ILQROptions
from ..models import brachiator as br
from ..models import maccepa as mc

QT = (1e4, 1e4, 10.0, 10.0)
R1 = (1e-4, 1e-4)
R2 = 0.01
D_START = 0.42
D_TARGET = 0.46
T_NOMINAL = 0.8
N_STEPS = 400
INTEGRATOR = "rk4"
SOLVER_OPTIONS = ILQROptions(mu_min=1e-3, mu_init=1e-2, max_iter=300)


# ---- callables at module level (stable identities: compiled code is shared) -------------
def dynamics_variable(x, u, p):
    return br.dynamics(x, u, p["robot"], p["act"])


def running_variable(x, u, p):
    F = br.spring_tension(x, p["act"])
    return u @ (p["R1"] * u) + p["R2"] * F ** 2


def _full_u(u, p):
    return jnp.array([u[0], p["u2"]])


def dynamics_fixed(x, u, p):
    return br.dynamics(x, _full_u(u, p), p["robot"], p["act"])


def running_fixed(x, u, p):
    return running_variable(x, _full_u(u, p), p)


def initial_fixed(x0, p):
    return x0.at[5].set(p["u2"])


def gripper_cost(x, p):
    e = br.gripper(x, p["robot"]) - p["target"]
    return e @ (p["QT"] * e)


def make_params(d_target=D_TARGET, robot=None, act=None, QT_=QT, R1_=R1, R2_=R2, u2=None):
    p = {"robot": robot or br.BrachiatorParams(), "act": act or mc.MaccepaParams(),
         "target": jnp.array([d_target, 0.0, 0.0, 0.0]), "QT": jnp.asarray(QT_, dtype=float),
         "R1": jnp.asarray(R1_, dtype=float), "R2": jnp.asarray(R2_, dtype=float)}
    if u2 is not None:
        p["u2"] = jnp.asarray(float(u2))
    return p


def swing_problem(d_start=D_START, d_target=D_TARGET, T=T_NOMINAL, N=N_STEPS,
                  integrator=INTEGRATOR, fixed_stiffness=False, u2=0.3, robot=None,
                  act=None) -> HybridProblem:
    """Single-swing problem of Sect. 4.3 (variable stiffness) or 4.4 (fixed stiffness).

    Raises:
        ValueError: naming the parameter, for a robot or actuator that is not physical
            (:func:`~stiffopt.models.brachiator.check_params`,
            :func:`~stiffopt.models.maccepa.check_params`), a bar distance out of reach or
            a fixed stiffness command outside the servo's range.
    """
    robot = br.check_params(robot or br.BrachiatorParams())
    act = mc.check_params(act or mc.MaccepaParams())
    lo_d, hi_d = abs(float(robot.l1) - float(robot.l2)), float(robot.l1) + float(robot.l2)
    for nm, d in (("d_start", d_start), ("d_target", d_target)):
        if not (np.isfinite(float(d)) and lo_d < float(d) < hi_d):
            raise ValueError(f"{nm}: expected a bar distance in ({lo_d:g}, {hi_d:g}) m, "
                             f"received {d!r}")
    if fixed_stiffness and not (np.isfinite(float(u2)) and
                                float(act.u2_min) <= float(u2) <= float(act.u2_max)):
        raise ValueError(f"u2: expected a fixed stiffness command in [{act.u2_min}, "
                         f"{act.u2_max}] rad, received {u2!r}")
    x0 = br.initial_state(d_start, robot, act)
    lo, hi = mc.bounds(act)
    if fixed_stiffness:
        return HybridProblem(
            [Phase(dynamics_fixed, running_fixed, N, T, "swing")], [], gripper_cost, 8, 1,
            x0=x0, params=make_params(d_target, robot, act, u2=u2), u_min=lo[:1], u_max=hi[:1],
            integrator=integrator, initial_state=initial_fixed)
    return HybridProblem(
        [Phase(dynamics_variable, running_variable, N, T, "swing")], [], gripper_cost, 8, 2,
        x0=x0, params=make_params(d_target, robot, act), u_min=lo, u_max=hi,
        integrator=integrator)


def gripper_offset(x, robot, target):
    """``(2,)`` planar position [m] of the gripper relative to the bar at ``target[:2]`` (JAX:
    usable in guards and batched code). Every gripper error of the package is its norm."""
    return br.gripper(jnp.asarray(x), robot)[:2] - jnp.asarray(target)[:2]


def gripper_error(x, problem: HybridProblem, target=None) -> float:
    """Distance [m] of the gripper from the target bar (``target``: default the problem's)."""
    p = problem.params
    e = np.asarray(gripper_offset(x, p["robot"], p["target"] if target is None else target))
    return float(np.hypot(*e))


def actuator_profiles(x, u_full, p):
    """``(torque, tension, stiffness)`` along states ``x (S, 8)`` (eqs. 34-36)."""
    a = p["act"]
    q, qm1, qm2 = x[:, 1], x[:, 4], x[:, 5]
    tau = jax.vmap(mc.joint_torque, in_axes=(0, 0, 0, None))(q, qm1, qm2, a)
    F = jax.vmap(mc.spring_tension, in_axes=(0, 0, 0, None))(q, qm1, qm2, a)
    k = jax.vmap(mc.joint_stiffness, in_axes=(0, 0, 0, None))(q, qm1, qm2, a)
    return np.asarray(tau), np.asarray(F), np.asarray(k)
