r"""Multi-phase brachiation of paper Sect. 5: swing-up, then two swings (eqs. 41-44).

Phases: 0 = swing-up on subsystem i = 1 (hand 1 holding, Table 1) from the suspended
posture to the bar at d1 = 0.40 m; 1 = swing on the flipped subsystem i = 2 to d2 = 0.42 m;
2 = swing on i = 1 to d3 = 0.46 m (distances from the bar held). The handhold map
(eqs. 42-43) sits between phases; via-point costs at each grasp and the terminal cost use
``Q = diag(1e4, 1e4, 10, 10)`` on the gripper relative to the target bar; running cost
``u'R1 u + R2 F^2``; time cost ``w_T T1`` with ``w_T = 1``.

Joint-limit penalty (swing-up only): ``w_q * max(0, |q2| - 1.745)^2``. It is soft because the
grasp posture needs ``|q2| ~ 2.24 rad``; the paper does not give its weight, we use
``w_q = 300`` by default and report J for 100, 300 and 1000.
"""
from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from ..hybrid import HybridProblem, Phase, Transition, discrete_step
from ..ilqr import ILQROptions
from ..models import brachiator as br
from ..models import maccepa as mc
from .brachiation import gripper_offset

D_BARS = (0.40, 0.42, 0.46)
T_NOMINAL = (5.2, 0.7, 0.8)     # T1 = 5.2, T2 = 5.9, Tf = 6.7 s
PAPER = {"T_switch": [5.259, 6.033], "T_f": 6.835, "J": 37.815,
         "sequential": {"J": 101.053, "final_error_m": 0.0697},
         "multiphase": {"J": 50.228, "final_error_m": 0.0020, "max_error_m": 0.0109}}
Q2_MAX = 1.745
W_Q = 300.0
COARSE_DT = 0.01
"""Step of the initialization chain's solves (the experiment refines them to dt = 5 ms)."""
SOLVER_OPTIONS = ILQROptions(max_iter=1500, tol=1e-7)
"""Inner solves: the library's scale-free regularization (defaults), a stationarity tolerance
of 1e-7 and a cap the swing-up alone needs (it converges after 595-955 iterations at
dt = 10 ms, w_q = 100-1000). ``tol * |J|`` (about 5e-6 at J ~ 48) is the largest reduction
the local model (with the regularization of the last step) may still predict at a converged
solve; for the grasp costs ``1e4 |e|^2`` that is what moving a gripper 3 mm off its bar by
0.08 um would change. Measured: a restart of a converged solve (regularization back at 0)
lowers J by 6e-10 |J| (dt = 5 ms, 1 iteration) and 1.9e-4 |J| (dt = 10 ms, 62 iterations).
At the library's 1e-8 several of these solves (and of the swing-ups alone) end ``STALLED``
instead: ten accepted steps in a row each lower J by less than 1e-8 |J| while the model
still predicts more (docs/findings.md)."""


def dyn_hand1(x, u, p):
    return br.dynamics(x, u, p["robot"], p["act"])


def dyn_hand2(x, u, p):
    return br.dynamics(x, u, p["robot_flipped"], p["act"])


def running(x, u, p):
    F = br.spring_tension(x, p["act"])
    return u @ (p["R1"] * u) + p["R2"] * F ** 2


def running_swingup(x, u, p):
    excess = jnp.maximum(jnp.abs(x[1]) - p["q2_max"], 0.0)
    return running(x, u, p) + p["w_q"] * excess ** 2


def _grip_cost(x, robot, target, Q):
    e = br.gripper(x, robot) - jnp.array([target, 0.0, 0.0, 0.0])
    return e @ (Q * e)


def via_bar1(x, p):
    return _grip_cost(x, p["robot"], p["d"][0], p["Q"])


def via_bar2(x, p):
    return _grip_cost(x, p["robot_flipped"], p["d"][1], p["Q"])


def final_bar3(x, p):
    return _grip_cost(x, p["robot"], p["d"][2], p["Q"])


def handhold(x, p):
    return br.handhold_reset(x)


def swingup_time_cost(d, p):
    return p["w_T"] * d[0]


def params(w_q=W_Q, d=D_BARS):
    robot = br.BrachiatorParams()
    return {"robot": robot, "robot_flipped": br.flipped(robot), "act": mc.MaccepaParams(),
            "R1": jnp.array([1e-4, 1e-4]), "R2": jnp.asarray(0.01),
            "Q": jnp.array([1e4, 1e4, 10.0, 10.0]), "d": jnp.asarray(d),
            "w_T": jnp.asarray(1.0), "w_q": jnp.asarray(w_q), "q2_max": jnp.asarray(Q2_MAX)}


def steps(dt, durations=T_NOMINAL):
    """Steps per phase for a step of about ``dt`` over ``durations`` (the nominal ones)."""
    return tuple(max(1, int(round(T / dt))) for T in durations)


def multiswing_problem(dt=0.005, w_q=W_Q, durations=T_NOMINAL) -> HybridProblem:
    """The three-phase movement with steps of about ``dt`` over ``durations`` (the step
    counts follow the durations: with the nominal ones' counts other durations changed
    the step silently)."""
    N = steps(dt, durations)
    lo, hi = mc.bounds(mc.MaccepaParams())
    return HybridProblem(
        [Phase(dyn_hand1, running_swingup, N[0], durations[0], "swing-up"),
         Phase(dyn_hand2, running, N[1], durations[1], "swing 2"),
         Phase(dyn_hand1, running, N[2], durations[2], "swing 3")],
        [Transition(handhold, via_bar1), Transition(handhold, via_bar2)], final_bar3, 8, 2,
        x0=np.zeros(8), params=params(w_q), u_min=lo, u_max=hi, integrator="rk4",
        duration_cost=swingup_time_cost)


def swingup_problem(dt=0.005, w_q=W_Q) -> HybridProblem:
    lo, hi = mc.bounds(mc.MaccepaParams())
    return HybridProblem([Phase(dyn_hand1, running_swingup, steps(dt)[0], T_NOMINAL[0],
                                "swing-up")], [], via_bar1, 8, 2, x0=np.zeros(8),
                         params=params(w_q), u_min=lo, u_max=hi, integrator="rk4")


def pumping_controls(N, T, gain=3.0, u2=0.8):
    """Initial swing-up controls from the energy-pumping law ``u1 = -(pi/2) tanh(3 dq1)``."""
    p = params()
    F = jax.jit(lambda x, u, dt: discrete_step(dyn_hand1, "rk4")(x, u, dt, p))
    x = np.zeros(8)
    x[0] = 0.01  # a small push off the equilibrium, where the pumping law is silent
    us = []
    for _ in range(N):
        u = np.array([-np.pi / 2 * np.tanh(gain * x[2]), u2])
        us.append(u)
        x = np.asarray(F(jnp.asarray(x), jnp.asarray(u), T / N))
    return np.asarray(us)


def grasp_errors(sol, problem):
    """Distance of the gripper from each target bar at T1^-, T2^-, Tf [m]; ``sol``: a
    :class:`~stiffopt.Solution` or its per-phase states ``x`` (a sequence of ``(N_j+1, 8)``)."""
    xs = sol.x if hasattr(sol, "x") else sol
    p = problem.params
    robots = [p["robot"], p["robot_flipped"], p["robot"]]
    return [float(np.hypot(*np.asarray(gripper_offset(xs[j][-1], robots[j],
                                                      jnp.array([p["d"][j], 0.0])))))
            for j in range(3)]
