r"""Hopping part of the robustness study (issue 16): push map and uneven ground, the
time-indexed feedback law against the receding-horizon controller (:mod:`stiffopt.mpc`).

the push map of :func:`stiffopt.experiments.hopping.robustness_map`
  (8 magnitudes x 5 phases of the cycle, 6 s runs) and runs over uneven ground.

Uneven ground (our model; the issue leaves it open): the ground is a sequence of cells
0.1 m wide, each with a height drawn uniformly in ``+-A``; a stride is about 1 m, so every
touch-down lands on a new random height. The flight guard is the foot's height above the
cell under it. Both controllers measure the hip height relative to the ground under the
last contact (the foot's height at touch-down, as a robot knows it from its leg), so the
planner's ground stays at 0; what changes is *when* the touch-down comes.

MPC (our choices, measured in docs/findings.md, session mpc3): re-plans at touch-down and
at lift-off, two cycles ahead (``horizon_cycles = 2``, the wrap transition
:data:`HOP_WRAP`: the lift-off map with a via-point cost on ``r - r0``). With one cycle,
re-planning at both events lost the pushes that the feedback law recovers; re-planning at
lift-off only fell over +-5 cm ground.

The delayed MPC waits for each re-plan's CPU time (``delay_clock="cpu"``, the setting
``hop_delay_clock`` of :data:`~stiffopt.experiments.robustness.FULL`), as the multi-swing's
does and for the same reason: on the 2-core CPU shared with other processes the wall time
of identical re-plans varied 3-10x with the others' load (session mpc3: median 269 ms at
load average 10-15 against 60 ms at load 1), so a wall-clock delay measured the machine's
load, not the controller. The CPU time counts the XLA threads together, never less than
the work done.
"""
from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from ..hybrid import Transition
from ..models import hopper as hp
from ..mpc import MPCController, replan_summary
from ..problems import hopping as H
from ..simulate import EventPhase, simulate_events

CELL = 0.1


def hopping_plan():
    from ..temporal import TemporalOptions, solve_spatiotemporal
    gait = H.passive_gait()
    prob = H.cycle_problem(gait)
    u0 = np.array([0.0, 0.0, gait["k_h"], gait["k_l"]])
    sol = solve_spatiotemporal(prob, u0, temporal=TemporalOptions(trust_radius=0.05, tol=1e-5),
                               options=H.SOLVER_OPTIONS)
    return prob, sol, gait


def _liftoff(x, p):
    return hp.liftoff_reset(x)


def liftoff_cost(x, p):
    """Via-point cost of a planned lift-off inside a horizon of several hopping cycles:
    the leg at its rest length, ``Q_foot (r - r0)^2`` (the real lift-off is the event
    ``r = r0``; a plan that lifts off elsewhere would mistime it)."""
    return p["Q_foot"] * (x[4] - p["hop"].r0) ** 2


#: the hopper's wrap from stance to the next flight (lift-off map and its via-point cost)
HOP_WRAP = Transition(_liftoff, liftoff_cost)


def controller(prob, sol, opts, delay=False, cyclic=False, cycles=1, params=None,
                estimator=None, tail_steps=None, lookahead_steps=None):
    """A study's MPC (``delay``: waiting for its compute), compiled (warmed up)."""
    c = MPCController(prob, sol, opts._replace(apply_delay=delay), cyclic=cyclic, params=params,
                      horizon_cycles=cycles, wrap=HOP_WRAP if cycles > 1 else None,
                      tail_steps=tail_steps, lookahead_steps=lookahead_steps,
                      estimator=estimator)
    c.warmup()
    return c


def _terrain_guard(x, q):
    """Touch-down on the cell of ground under the foot."""
    f = hp.foot(x)
    i = jnp.clip(jnp.floor(f[0] / CELL).astype(int) + 5, 0, q["ground"].shape[0] - 1)
    return hp.touchdown_guard(x, q["hop"]) - q["ground"][i]


def _terrain_phases():
    """The hopper's phases with the touch-down on uneven ground (module-level callables:
    every terrain runs the code compiled for the first)."""
    ph = H.event_phases()
    return [EventPhase(ph[0].dynamics, _terrain_guard, -1.0, ph[0].reset), ph[1]]


def _relative(policy):
    """The policy fed the hip height relative to the ground of the last contact."""
    state = {"h": 0.0, "phase": 0}

    def pol(j, t, x):
        if j == 1 and state["phase"] == 0:
            state["h"] = float(hp.foot(jnp.asarray(x))[1])
        state["phase"] = j
        z = np.array(x, float)
        z[1] -= state["h"]
        return policy(j, t, z)
    return pol


def hop_run(policy, x0, t_end, ground=None, pushes=()):
    """Event-based hopping (control at the plan's rate); ``ground``: cell heights (None:
    flat). Returns ``(hops before a fall, fell)``."""
    p = hp.HopperParams()
    if ground is None:
        sim = H.run_cycles(policy, x0, t_end, pushes=pushes)
        return sim["cycles"], sim["failed"]
    params = {"hop": p, "ground": jnp.asarray(ground)}
    sim = simulate_events(_terrain_phases(), x0, _relative(policy), params, t_end=t_end,
                          control_dt=(4e-3, 2e-3), failure=lambda x: H.fallen(x, p),
                          # a foot that left a step's edge may be below the next cell at
                          # once: the touch-down guard is watched from 0.1 s into the flight
                          arm_after=(0.1, 0.0),
                          max_events=10 ** 6)
    return sum(1 for _, j in sim["events"] if j == 0), sim["failed"]


def hopping_study(prob, sol, gait, opts, mags, phases, hops, amplitudes=(0.02, 0.05),
                  seeds=(0,), cycles=2, progress=None, opts_delayed=None, tail_steps=None):
    """The push map (6 s runs; recovered: no fall) and runs of ``hops`` hops over uneven
    ground (one terrain per amplitude and seed) for the time-indexed law, the MPC
    (``opts``) and the MPC with its compute delay (``opts_delayed``, default ``opts``; e.g.
    its ``delay_clock``), the MPC planning ``cycles`` cycles ahead (the cycles after the
    current one on ``tail_steps`` steps per phase where given).
    ``hops_uneven_*``: the fewest hops before a fall over the largest amplitude's runs (at
    most ``hops``)."""
    ctrl = {d: controller(prob, sol, opts if not d or opts_delayed is None else opts_delayed,
                           delay=d, cyclic=True, cycles=cycles, tail_steps=tail_steps)
            for d in (False, True)}
    fb = H.policy_of(sol)
    names = (("feedback", None), ("mpc", False), ("mpc_delayed", True))
    ok = {k: np.zeros((len(mags), len(phases)), bool) for k, _ in names}
    replans = []

    def run(d, *a, **kw):
        if d is None:
            return hop_run(fb, *a, **kw)
        c = ctrl[d]
        c.reset()
        n0 = len(c.replans)
        out = hop_run(c.policy, *a, **kw)
        replans.extend(c.replans[n0:])
        return out
    for i, fx in enumerate(mags):
        for j, ph in enumerate(phases):
            push = ((1.0 + ph * sol.final_time, 0.05, float(fx)),)
            for k, d in names:
                ok[k][i, j] = not run(d, gait["x0"], 6.0, pushes=push)[1]
            if progress:
                progress(f"push {fx:+.0f} N at phase {ph}: " +
                         ", ".join(f"{k} {ok[k][i, j]}" for k, _ in names))
    uneven = {}
    horizon = 0.55 * hops
    for A in amplitudes:
        for seed in seeds:
            ground = np.random.default_rng(seed).uniform(-A, A, int(horizon * 3.0 / CELL) + 20)
            ground[:10] = 0.0
            for k, d in names:
                t0 = time.perf_counter()
                n, fell = run(d, gait["x0"], horizon, ground=ground)
                uneven[f"{k}_{100 * A:g}cm_seed{seed}"] = {
                    "hops": min(n, hops), "hops_asked": int(hops), "fell": bool(fell),
                    "amplitude_m": float(A),
                    "seed": int(seed), "controller": k, "wall_s": time.perf_counter() - t0}
                if progress:
                    progress(f"uneven +-{100 * A:g} cm seed {seed} {k}: {n} hops, fell {fell}")

    def fewest(k, A):
        return min(v["hops"] for v in uneven.values()
                   if v["controller"] == k and v["amplitude_m"] == A)
    big = max(amplitudes) if len(amplitudes) else None
    return {"pushes_total": int(ok["feedback"].size),
            **{f"pushes_recovered_{k}": int(ok[k].sum()) for k, _ in names},
            **{f"hops_uneven_{k}": fewest(k, big) for k, _ in names if big is not None},
            **{f"hops_uneven_{k}_{100 * A:g}cm": fewest(k, A) for k, _ in names
               for A in amplitudes},
            "hops_target": hops, "seeds": list(map(int, seeds)), "uneven": uneven,
            "magnitudes_N": list(map(float, mags)), "phases": list(map(float, phases)),
            **{f"map_{k}": ok[k].tolist() for k, _ in names},
            "replan_ms": replan_summary(replans)}, replans
