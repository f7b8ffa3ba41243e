r"""The hopper of paper Sect. 6 as a problem: passive gait, one-cycle problem, event-based running.

Passive initial condition (Sect. 6.2-6.3, ``hopper.md`` Sect. 5): with ``u = [0, 0, k_h,
k_l]`` and prescribed lift-off speed ``xd0 = 2.0 m/s`` and leg angle ``theta0 = -6 deg``,
the symmetric periodic gait is found by shooting on ``z = (yd0, phi0, phid0, k_h)`` with
four symmetry residuals (``theta = phi = 0`` at the flight apex and at mid-stance), for the
nominal leg stiffness ``k_l = 20448.6 N/m`` (calibrated in ``hopper.md`` so that the passive
flight lasts the paper's 0.410 s). The initial guess comes from the synchronization rules.

One cycle (eqs. 51-52): flight (phase 0) then stance (phase 1), touch-down map between them.
Our weights (the paper gives none):

* periodicity terminal cost on ``Delta_LO(x(T_f)) - x0``, zero weight on ``x_com`` and on
  ``dr`` (which the lift-off map resets): ``Q_Tf = 1000`` on ``y, theta, phi, r`` and ``100``
  on the velocities;
* touch-down via-point: ``Q_{T1,1} = 1e4`` on the foot height, ``Q_{T1,2} = 10`` on ``mu^2``;
* running: ``R = diag(1e-2, 1e-2, 1e-3, 1e-7)`` on ``u`` (small weights on the stiffnesses).

Why these: in a scan (fixed-time solves, 12 s event-based runs) the periodicity weight set
whether the feedback law stabilizes the gait: with ``Q_Tf = 100`` every weight set we tried
fell within 6-9 hops; with ``Q_Tf = 1000`` the runs went on. ``R`` was raised from
``1e-3..1e-9`` because tiny stiffness weights give gains of order 1e6 that saturate.

Discretization: RK4, 100 flight steps and 40 stance steps; nominal durations from the
passive orbit.

Task errors (event-based running): the time-indexed feedback law of each phase is
re-indexed from the event that started the phase; if a phase lasts longer than planned,
the last control and gain are held until its event occurs. A hop is counted only for a
flight and a stance that really happened (each longer than ``min_phase`` = 1 ms, ending in
a lift-off); a shorter phase is chattering (a reset landing on the next guard, e.g. on a
step of the terrain) and ends the run as a failure with its reason. After a push, "the
periodic gait resumed" (:func:`gait_resumed`) means the last 3 lift-off states are within
``GAIT_TOL`` of the undisturbed run's periodic lift-off state.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

from ..hybrid import HybridProblem, Phase, Transition
from ..ilqr import ILQROptions
from ..models import hopper as hp
from ..simulate import EventPhase, simulate_events

XD0 = 2.0
THETA0 = np.deg2rad(-6.0)
K_LEG = 20448.6
PAPER = {"T1": 0.410, "T_f": 0.487, "J_complete": 1.624, "T1_ind": 0.410, "T_stance_ind": 0.080,
         "J_individual": 1.686, "cycles_individual": 25}
Q_TF = np.array([0.0, 1000.0, 1000.0, 1000.0, 1000.0, 100.0, 100.0, 100.0, 100.0, 0.0])
Q_FOOT, Q_MU = 1e4, 10.0
R = np.array([1e-2, 1e-2, 1e-3, 1e-7])
N_FLIGHT, N_STANCE = 100, 40
SOLVER_OPTIONS = ILQROptions(max_iter=300, mu_min=1e-6, mu_init=0.0, mu_relative=False,
                             reg_alpha=0.0)   # the absolute schedule it was tuned with


# ------------------------------------------------------------------ passive periodic gait
_JIT_FLIGHT = jax.jit(hp.flight_dynamics)
_JIT_STANCE = jax.jit(hp.stance_dynamics)


def _passive_flows(k_h, k_l, p):
    u = jnp.array([0.0, 0.0, k_h, k_l])
    fl = lambda t, x: np.asarray(_JIT_FLIGHT(x, u, p))  # noqa: E731
    st = lambda t, x: np.asarray(_JIT_STANCE(x, u, p))  # noqa: E731
    return fl, st


def _flight_passive(x0, k_h, p, t):
    """Closed-form passive flight angles at time t (``hopper.md`` Sect. 1.4)."""
    J = p.Jl * p.Jb / (p.Jl + p.Jb)
    w = np.sqrt(k_h / J)
    psi0, dpsi0 = x0[3] - x0[2], x0[8] - x0[7]
    H = p.Jl * x0[7] + p.Jb * x0[8]
    c = (p.Jl * x0[2] + p.Jb * x0[3]) / (p.Jl + p.Jb) + H / (p.Jl + p.Jb) * t
    psi = psi0 * np.cos(w * t) + dpsi0 / w * np.sin(w * t)
    return c - p.Jb / (p.Jl + p.Jb) * psi, c + p.Jl / (p.Jl + p.Jb) * psi


def _residuals(z, xd0, theta0, k_l, p):
    yd0, phi0, phid0, k_h = z
    x0 = hp.liftoff_state(xd0, theta0, yd0, phi0, phid0, p)
    th_a, ph_a = _flight_passive(x0, k_h, p, yd0 / p.g)
    fl, st = _passive_flows(k_h, k_l, p)
    td = lambda t, x: x[1] - p.r0 * np.cos(x[2])  # noqa: E731
    td.terminal, td.direction = True, -1
    r1 = solve_ivp(fl, (0, 5.0), x0, events=td, method="DOP853", rtol=1e-12, atol=1e-12)
    if not len(r1.t_events[0]):
        return np.array([th_a, ph_a, 10.0, 10.0])
    xs = np.asarray(hp.touchdown_reset(jnp.asarray(r1.y_events[0][0]), p))
    ms = lambda t, x: x[9]  # noqa: E731
    ms.terminal, ms.direction = True, 1
    r2 = solve_ivp(st, (0, 1.0), xs, events=ms, method="DOP853", rtol=1e-12, atol=1e-12)
    if not len(r2.t_events[0]):
        return np.array([th_a, ph_a, 10.0, 10.0])
    xm = r2.y_events[0][0]
    return np.array([th_a, ph_a, xm[2], xm[3]])


def passive_gait(xd0=XD0, theta0=THETA0, k_l=K_LEG, p=hp.HopperParams(), T1_guess=0.41):
    """Symmetric passive periodic gait through (``xd0``, ``theta0``) for leg stiffness ``k_l``.

    Returns:
        dict with ``x0`` (10,) lift-off state, ``k_h``, ``k_l``, ``T1`` flight time,
        ``T_stance``, ``residual`` (max abs of the four symmetry residuals).

    Raises:
        ValueError: for a leg stiffness that is not a positive number, and where the solve
            found no gait: symmetry residuals above :data:`GAIT_RESIDUAL`, or a stance
            shorter than a tenth of the spring's half period (a degenerate orbit that
            touches down and lifts off at once, with residuals of 1e-16).
    """
    if not (np.isfinite(k_l) and k_l > 0):
        raise ValueError(f"k_l: expected a leg stiffness > 0 N/m, received {k_l!r}")
    hp.check_params(p)
    J = p.Jl * p.Jb / (p.Jl + p.Jb)
    Ts = np.pi * np.sqrt(p.M / k_l)                       # rule 1
    k_h = J * (2 * np.pi / (T1_guess + Ts)) ** 2          # rule 2
    z0 = np.array([p.g * T1_guess / 2, 0.0, 0.0, k_h])    # rule 3 (phi from the solve)
    sol = least_squares(_residuals, z0, args=(xd0, theta0, k_l, p), xtol=1e-15, ftol=1e-15,
                        gtol=1e-15, x_scale=[1.0, 0.01, 0.1, 10.0])
    yd0, phi0, phid0, k_h = sol.x
    x0 = hp.liftoff_state(xd0, theta0, yd0, phi0, phid0, p)
    cyc = passive_cycle(x0, k_h, k_l, p)
    residual = float(np.max(np.abs(sol.fun)))
    if not residual <= GAIT_RESIDUAL or not cyc["T_stance"] >= 0.1 * Ts:
        raise ValueError(f"passive_gait: no periodic gait through xd0 = {xd0}, theta0 = "
                         f"{theta0} for k_l = {k_l}: symmetry residual {residual:.3g} (at "
                         f"most {GAIT_RESIDUAL:g}), stance {cyc['T_stance']:.3g} s (the "
                         f"spring's half period {Ts:.3g} s)")
    return {"x0": x0, "k_h": float(k_h), "k_l": float(k_l), "T1": cyc["T1"],
            "T_stance": cyc["T_stance"], "residual": residual,
            "x_after_cycle": cyc["x_end"], "mu_touchdown": cyc["mu_td"]}


GAIT_RESIDUAL = 1e-8
"""The largest symmetry residual of a gait :func:`passive_gait` returns."""


def passive_cycle(x0, k_h, k_l, p=hp.HopperParams()):
    fl, st = _passive_flows(k_h, k_l, p)
    td = lambda t, x: x[1] - p.r0 * np.cos(x[2])  # noqa: E731
    td.terminal, td.direction = True, -1
    r1 = solve_ivp(fl, (0, 5.0), x0, events=td, method="DOP853", rtol=1e-12, atol=1e-12)
    xm = r1.y_events[0][0]
    mu_td = float(hp.mu(jnp.asarray(xm), p))
    xs = np.asarray(hp.touchdown_reset(jnp.asarray(xm), p))
    lo = lambda t, x: x[4] - p.r0  # noqa: E731
    lo.terminal, lo.direction = True, 1
    r2 = solve_ivp(st, (1e-9, 1.0), xs, events=lo, method="DOP853", rtol=1e-12, atol=1e-12)
    xe = np.asarray(hp.liftoff_reset(jnp.asarray(r2.y_events[0][0])))
    return {"T1": float(r1.t_events[0][0]), "T_stance": float(r2.t_events[0][0]),
            "x_end": xe, "mu_td": mu_td}


# ------------------------------------------------------------------ event-based running, task errors
def _flight(x, u, q):
    return hp.flight_dynamics(x, u, q["hop"])


def _touchdown(x, q):
    return hp.touchdown_guard(x, q["hop"])


def _touchdown_reset(x, q):
    return hp.touchdown_reset(x, q["hop"])


def _stance(x, u, q):
    return hp.stance_dynamics(x, u, q["hop"])


def _liftoff(x, q):
    return hp.liftoff_guard(x, q["hop"])


def _liftoff_reset(x, q):
    return hp.liftoff_reset(x)


def event_phases(p=hp.HopperParams()):
    """Flight and stance for :func:`stiffopt.simulate.simulate_events` (parameters
    ``{"hop": HopperParams}``). Module-level callables, so that every simulation, of any
    hopper, runs the code compiled for the first."""
    return [EventPhase(_flight, _touchdown, -1.0, _touchdown_reset),
            EventPhase(_stance, _liftoff, 1.0, _liftoff_reset)]


def fallen(x, p=hp.HopperParams()):
    return bool(x[1] < 0.2 or x[4] < 0.3 or abs(x[2]) > 1.0 or abs(x[3]) > 1.0)


def count_hops(sim, min_phase=1e-3) -> int:
    """Hops that really happened: lift-offs ending a stance of at least ``min_phase`` that
    followed a flight (from the start or a touch-down) of at least ``min_phase``."""
    ev, dur = sim["events"], sim["phase_durations"]
    return sum(1 for k, (_, j) in enumerate(ev)
               if j == 1 and k >= 1 and ev[k - 1][1] == 0 and dur[k] >= min_phase
               and dur[k - 1] >= min_phase)


def liftoff_states(sim):
    """``(H, n)`` states at the lift-off events (before the reset, which only zeroes ``dr``)."""
    idx = [k for k, (_, j) in enumerate(sim["events"]) if j == 1]
    return sim["event_states"][idx]


GAIT_TOL = 0.02
_GAIT_INDICES = np.array([1, 2, 3, 5, 6, 7, 8])  # y, theta, phi and the velocities but dr


def gait_resumed(sim, x_ref, tol=GAIT_TOL, last=3) -> bool:
    """Whether the periodic gait resumed: each of the last ``last`` lift-off states is within
    ``tol`` (max abs over ``y, theta, phi, xd, yd, thetad, phid``; ``x_com`` grows, ``r``
    and ``dr`` are set by the lift-off) of the periodic lift-off state ``x_ref``."""
    lo = liftoff_states(sim)
    if sim["failed"] or len(lo) < last:
        return False
    err = np.abs(lo[-last:, _GAIT_INDICES] - np.asarray(x_ref)[_GAIT_INDICES])
    return bool(np.max(err) <= tol)


def run_cycles(policy, x0, t_end, p=hp.HopperParams(), pushes=(), control_dt=1e-3,
               min_phase=1e-3, ground=None):
    """Event-based running with ``policy(phase, t_in_phase, x)``; pushes are
    ``(t0, duration, fx)``; ``ground(x_foot) -> height`` (jax-traceable) replaces flat
    ground in the touch-down guard.

    Returns:
        The simulation dict of :func:`~stiffopt.simulate.simulate_events` plus ``cycles``:
        the hops that really happened (:func:`count_hops`: a flight then a stance, each of
        at least ``min_phase``, ending in a lift-off, before any failure). Chattering
        (a phase shorter than ``min_phase``) and a run stopped at the event cap are
        failures with their reason.
    """
    for k, push in enumerate(pushes):    # a push that can never act is refused, not ignored
        t0, dur, fx = (float(v) for v in push)
        if not (np.isfinite(t0) and np.isfinite(dur) and np.isfinite(fx)
                and dur > 0 and 0 <= t0 < t_end):
            raise ValueError(f"pushes[{k}]: expected (t0, duration, fx) finite with duration > 0 "
                             f"and 0 <= t0 < t_end = {t_end}, received {tuple(push)}")

    def dist(t, x, phase):
        z = np.zeros(10)
        for t0, dur, fx in pushes:
            if t0 <= t < t0 + dur:
                z += hp.push_acceleration(x, fx, phase, p)
        return z

    def fail(x):
        return fallen(x, p)

    phases = event_phases(p)
    if ground is not None:
        phases[0].guard = lambda x, q: hp.foot(x)[1] - ground(hp.foot(x)[0])
    sim = simulate_events(phases, x0, policy, {"hop": p}, t_end=t_end,
                          control_dt=control_dt, failure=fail, min_phase=min_phase,
                          disturbance=dist if pushes else None)
    if sim["capped"]:
        sim["failed"], sim["reason"] = True, f"event cap reached at t = {sim['t'][-1]:.3f} s"
    sim["cycles"] = count_hops(sim, min_phase)
    return sim


# ------------------------------------------------------------------ one-cycle optimization
def f_flight(x, u, p):
    return hp.flight_dynamics(x, u, p["hop"])


def f_stance(x, u, p):
    return hp.stance_dynamics(x, u, p["hop"])


def effort(x, u, p):
    return u @ (p["R"] * u)


def touchdown_cost(x, p):
    """Eq. 52: foot height and energy-loss coefficient before the impact."""
    return p["Q_foot"] * hp.foot(x)[1] ** 2 + p["Q_mu"] * hp.mu(x, p["hop"]) ** 2


def touchdown(x, p):
    return hp.touchdown_reset(x, p["hop"])


def periodicity_cost(x, p):
    """Eq. 51's terminal term, on the lifted-off state (``dr`` reset) against ``x0``."""
    e = hp.liftoff_reset(x) - p["x_ref"]
    return e @ (p["Q_Tf"] * e)


def cycle_problem(gait=None, N=(N_FLIGHT, N_STANCE), p=hp.HopperParams()) -> HybridProblem:
    """One hopping cycle (flight, touch-down, stance) with the cost of eqs. 51-52 (the
    hopper's parameters checked: :func:`~stiffopt.models.hopper.check_params`)."""
    hp.check_params(p)
    gait = gait or passive_gait(p=p)
    params = {"hop": p, "R": jnp.asarray(R), "Q_foot": jnp.asarray(Q_FOOT),
              "Q_mu": jnp.asarray(Q_MU), "Q_Tf": jnp.asarray(Q_TF),
              "x_ref": jnp.asarray(gait["x0"])}
    return HybridProblem(
        [Phase(f_flight, effort, N[0], gait["T1"], "flight"),
         Phase(f_stance, effort, N[1], gait["T_stance"], "stance")],
        [Transition(touchdown, touchdown_cost)], periodicity_cost, 10, 4, x0=gait["x0"],
        params=params, u_min=hp.U_MIN, u_max=hp.U_MAX, integrator="rk4")


def policy_of(sol):
    """Time-indexed feedback law per phase, re-indexed at each event (holds past the end)."""
    def pol(j, t, x):
        return sol.policy(j, t, x, bounds=(hp.U_MIN, hp.U_MAX))
    return pol
