r"""The suite's problems beyond the paper, each defined once (see :mod:`suite.spec`).

Numbers are our own choices unless a source is named; all use SI units and angles in
radians measured from the hanging-down position (upright = :math:`\pi`).

* ``pendulum``: torque-limited pendulum swing-up, free T. :math:`|u| \le 3` N m against
  :math:`mgl = 9.81` N m, so it must pump.
* ``acrobot``: Spong's acrobot (two uniform rods, torque at the elbow, :math:`|u| \le 8`),
  swing-up from hanging, free T.
* ``cartpole_fixed`` / ``cartpole_free``: the cart-pole of issue 15: RK4, N = 100,
  :math:`|F| \le 20` N, terminal penalty to the upright state, running cost :math:`u^Tu`
  plus :math:`w_T T`, start u = 0 at T = 2 s (fixed at 2 s, or free).
* ``quadrotor``: planar quadrotor from rest to a hover point 1 m right and 1 m up, free T,
  thrusts in [0, 4] N, started at the hover thrust (u = 0 is a free fall).
* ``unicycle``: parking a unicycle (heading and position) at the origin, fixed T = 4 s,
  unconstrained (the trajax peer applies).
* ``bounce``: a point mass with a small thrust, thrown at the floor: phase 1 flies to an
  impact at a via point on the floor, the reset map reflects the vertical velocity with
  restitution 0.8, phase 2 flies to a catch point; both phase durations free.
* ``via3``: a point mass with quadratic drag through two via points to a goal at rest,
  three phases with free durations.
* ``trajax_cartpole``: google/trajax ``benchmarks/ilqr_benchmark.py``: its cart-pole
  (cart 10 kg, pole 1 kg, 0.5 m), Euler with dt = 0.1 s, 50 steps, force
  :math:`5\tanh u`, stage cost :math:`0.1\,e^Te + 0.01\,u^Tu` per step with the angle error
  wrapped into :math:`[0, 2\pi)`, final cost :math:`1000\,e^Te`, x0 = (0, 0.2, 0, -0.1).
  stiffopt integrates :math:`h\,dt`, so its running cost is the stage cost / dt.
"""
from __future__ import annotations

import numpy as np

from .spec import JNP, PhaseSpec, SuiteProblem, sq, sqdist

G = 9.81


def _ctrl_cost(x, u, p, M=JNP):
    return p["r"] * sq(u, u.shape[0])


def _time_cost(d, p, M=JNP):
    return p["wT"] * sum(d[i] for i in range(d.shape[0]))


def _terminal_to_goal(x, p, M=JNP):
    return p["wf"] * sqdist(x, p["goal"], x.shape[0])


# ------------------------------------------------------------------------ pendulum
def pendulum_dynamics(x, u, p, M=JNP):
    return M.vec(x[1], -G / p["l"] * M.sin(x[0]) - p["b"] * x[1] + u[0] / (p["m"] * p["l"] ** 2))


def pendulum(N=100) -> SuiteProblem:
    return SuiteProblem(
        "pendulum", [PhaseSpec(pendulum_dynamics, _ctrl_cost, N, 2.0, "swing")], [],
        _terminal_to_goal, 2, 1, np.zeros(2),
        {"m": 1.0, "l": 1.0, "b": 0.1, "r": 0.1, "wT": 1.0, "wf": 100.0,
         "goal": np.array([np.pi, 0.0])},
        u_min=np.array([-3.0]), u_max=np.array([3.0]), duration_cost=_time_cost, free_time=True,
        note="torque-limited swing-up, free T")


# ------------------------------------------------------------------------- acrobot
def acrobot_dynamics(x, u, p, M=JNP):
    """Spong's acrobot: rods of mass 1 kg, length 1 m, centre 0.5 m, inertia 1/3 about the
    joint; torque only at the elbow."""
    m1 = m2 = 1.0
    l1, lc1, lc2, I1, I2 = 1.0, 0.5, 0.5, 1.0 / 3.0, 1.0 / 3.0
    q1, q2, d1, d2 = x[0], x[1], x[2], x[3]
    c2, s2, s1, s12 = M.cos(q2), M.sin(q2), M.sin(q1), M.sin(q1 + q2)
    a = I1 + I2 + m2 * l1 ** 2 + 2 * m2 * l1 * lc2 * c2
    b = I2 + m2 * l1 * lc2 * c2
    h = m2 * l1 * lc2 * s2
    r1 = 2 * h * d1 * d2 + h * d2 ** 2 - (m1 * lc1 + m2 * l1) * G * s1 - m2 * lc2 * G * s12
    r2 = -h * d1 ** 2 - m2 * lc2 * G * s12 + u[0]
    det = a * I2 - b * b
    return M.vec(d1, d2, (I2 * r1 - b * r2) / det, (-b * r1 + a * r2) / det)


def acrobot(N=100) -> SuiteProblem:
    return SuiteProblem(
        "acrobot", [PhaseSpec(acrobot_dynamics, _ctrl_cost, N, 3.0, "swing")], [],
        _terminal_to_goal, 4, 1, np.zeros(4),
        {"r": 0.1, "wT": 1.0, "wf": 100.0, "goal": np.array([np.pi, 0.0, 0.0, 0.0])},
        u_min=np.array([-8.0]), u_max=np.array([8.0]), duration_cost=_time_cost, free_time=True,
        note="Spong acrobot swing-up, free T")


# ------------------------------------------------------------------------ cart-pole
def cartpole_dynamics(x, u, p, M=JNP):
    """Cart-pole with a point-mass pole (theta = 0 hanging)."""
    mc, mp, l = p["mc"], p["mp"], p["l"]
    s, c, w = M.sin(x[1]), M.cos(x[1]), x[3]
    den = mc + mp * s ** 2
    acc = (u[0] + mp * s * (l * w ** 2 + G * c)) / den
    alpha = (-u[0] * c - mp * l * w ** 2 * c * s - (mc + mp) * G * s) / (l * den)
    return M.vec(x[2], x[3], acc, alpha)


def cartpole(N=100, free_time=False) -> SuiteProblem:
    return SuiteProblem(
        "cartpole_free" if free_time else "cartpole_fixed",
        [PhaseSpec(cartpole_dynamics, _ctrl_cost, N, 2.0, "swing")], [], _terminal_to_goal, 4, 1,
        np.zeros(4), {"mc": 1.0, "mp": 0.1, "l": 0.5, "r": 1.0, "wT": 1.0, "wf": 1000.0,
                      "goal": np.array([0.0, np.pi, 0.0, 0.0])},
        u_min=np.array([-20.0]), u_max=np.array([20.0]), duration_cost=_time_cost,
        free_time=free_time, note="issue 15's cart-pole, " + ("free" if free_time else "fixed")
        + " T from 2 s")


# ------------------------------------------------------------------------ quadrotor
def quadrotor_dynamics(x, u, p, M=JNP):
    f = u[0] + u[1]
    return M.vec(x[3], x[4], x[5], -f * M.sin(x[2]) / p["mass"],
                 f * M.cos(x[2]) / p["mass"] - G, p["arm"] * (u[0] - u[1]) / p["inertia"])


def _quad_running(x, u, p, M=JNP):
    return p["r"] * ((u[0] - p["hover"]) ** 2 + (u[1] - p["hover"]) ** 2)


def quadrotor(N=100) -> SuiteProblem:
    mass = 0.5
    return SuiteProblem(
        "quadrotor", [PhaseSpec(quadrotor_dynamics, _quad_running, N, 2.0, "fly")], [],
        _terminal_to_goal, 6, 2, np.zeros(6),
        {"mass": mass, "arm": 0.15, "inertia": 0.005, "hover": mass * G / 2, "r": 0.1,
         "wT": 1.0, "wf": 100.0, "goal": np.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])},
        u_min=np.zeros(2), u_max=np.full(2, 4.0), duration_cost=_time_cost, free_time=True,
        u_init=np.full(2, mass * G / 2), note="planar quadrotor to a hover point, free T")


# ------------------------------------------------------------------------- unicycle
def unicycle_dynamics(x, u, p, M=JNP):
    return M.vec(u[0] * M.cos(x[2]), u[0] * M.sin(x[2]), u[1])


def unicycle(N=100) -> SuiteProblem:
    return SuiteProblem(
        "unicycle", [PhaseSpec(unicycle_dynamics, _ctrl_cost, N, 4.0, "park")], [],
        _terminal_to_goal, 3, 2, np.array([-2.0, 1.0, 0.0]),
        {"r": 0.1, "wf": 100.0, "goal": np.zeros(3)}, note="parking, fixed T = 4 s")


# --------------------------------------------------------------- bounce (impact)
def ball_dynamics(x, u, p, M=JNP):
    """A point mass with thrust ``u`` and quadratic drag ``c |v| v`` (``c = 0``: ballistic)."""
    sp = M.sqrt(x[2] ** 2 + x[3] ** 2 + 1e-4)
    return M.vec(x[2], x[3], u[0] - p["drag"] * sp * x[2], u[1] - p["drag"] * sp * x[3] - p["g"])


def _bounce_reset(x, p, M=JNP):
    return M.vec(x[0], x[1], x[2], -p["e"] * x[3])


def _via(name):
    def via(x, p, M=JNP):
        return p["wv"] * sqdist(x, p[name], 2)
    via.__name__ = via.__qualname__ = f"via_{name}"
    return via


_VIA_FLOOR, _VIA_1, _VIA_2 = _via("floor"), _via("via1"), _via("via2")


def _catch(x, p, M=JNP):
    return p["wf"] * sqdist(x, p["goal"], 2)


def bounce(N=50) -> SuiteProblem:
    return SuiteProblem(
        "bounce", [PhaseSpec(ball_dynamics, _ctrl_cost, N, 0.5, "fall"),
                   PhaseSpec(ball_dynamics, _ctrl_cost, N, 0.5, "rebound")],
        [(_bounce_reset, _VIA_FLOOR)], _catch, 4, 2, np.array([0.0, 1.0, 1.0, 0.0]),
        {"g": G, "drag": 0.0, "e": 0.8, "r": 0.5, "wT": 0.1, "wv": 100.0, "wf": 100.0,
         "floor": np.array([1.0, 0.0]), "goal": np.array([2.0, 0.5])},
        duration_cost=_time_cost, free_time=True,
        note="impact with restitution 0.8 at a via point on the floor, free phase times")


def via3(N=30) -> SuiteProblem:
    return SuiteProblem(
        "via3", [PhaseSpec(ball_dynamics, _ctrl_cost, N, 1.0, f"leg{i + 1}") for i in range(3)],
        [(None, _VIA_1), (None, _VIA_2)], _terminal_to_goal, 4, 2, np.zeros(4),
        {"g": 0.0, "drag": 0.2, "r": 0.1, "wT": 1.0, "wv": 100.0, "wf": 100.0,
         "via1": np.array([1.0, 1.0]), "via2": np.array([2.0, 0.0]),
         "goal": np.array([3.0, 1.0, 0.0, 0.0])},
        duration_cost=_time_cost, free_time=True,
        note="two via points and a goal at rest, drag, three free durations")


# ---------------------------------------------------------------- trajax cart-pole
def trajax_cartpole_dynamics(x, u, p, M=JNP):
    """trajax's cart-pole (mass matrix H, Coriolis C, gravity G) with force ``5 tanh(u)``."""
    mc, mp, l = 10.0, 1.0, 0.5
    s, c = M.sin(x[1]), M.cos(x[1])
    F = 5.0 * M.tanh(u[0])
    h11, h12, h22 = mc + mp, mp * l * c, mp * l * l
    r1 = F + mp * x[3] * l * s * x[3]
    r2 = -mp * G * l * s
    det = h11 * h22 - h12 * h12
    return M.vec(x[2], x[3], (h22 * r1 - h12 * r2) / det, (-h12 * r1 + h11 * r2) / det)


def _wrapped_error(x, M):
    a = x[1] - np.pi
    return (x[0], a - 2 * np.pi * M.floor(a / (2 * np.pi)), x[2], x[3])


def _trajax_running(x, u, p, M=JNP):
    e = _wrapped_error(x, M)
    return (0.1 * sum(v ** 2 for v in e) + 0.01 * u[0] ** 2) / p["dt"]


def _trajax_terminal(x, p, M=JNP):
    return 1000.0 * sum(v ** 2 for v in _wrapped_error(x, M))


def trajax_cartpole(N=50) -> SuiteProblem:
    return SuiteProblem(
        "trajax_cartpole", [PhaseSpec(trajax_cartpole_dynamics, _trajax_running, N, 0.1 * N,
                                      "swing")], [], _trajax_terminal, 4, 1,
        np.array([0.0, 0.2, 0.0, -0.1]), {"dt": 0.1}, integrator="euler",
        note="google/trajax benchmarks/ilqr_benchmark.py (Euler, 50 steps, tanh force)")


def all_problems(small=False) -> list:
    """Every problem beyond the paper; ``small``: the CI sizes (fewer steps)."""
    if small:
        return [pendulum(40), acrobot(40), cartpole(40), cartpole(40, True), quadrotor(40),
                unicycle(40), bounce(20), via3(12), trajax_cartpole()]
    return [pendulum(), acrobot(), cartpole(), cartpole(free_time=True), quadrotor(), unicycle(),
            bounce(), via3(), trajax_cartpole()]
