"""``stiffopt simulate DIR``: re-run a saved brachiation controller on the continuous model.

Three modes, each writing its JSON (and the replay its figure) into ``--out`` (default: the
solution's folder ``DIR``):

* the planned-time replay, open loop or with the feedback law (``simulate.json``,
  ``simulate.png``);
* ``--event-based``: the swing ends when the gripper comes within ``--grasp-radius`` of the
  bar, not at the planned time (``simulate_event_based.json``);
* ``--mpc``: under the receding-horizon controller (:mod:`stiffopt.mpc`;
  ``simulate_mpc.json``).

The problem is rebuilt from the ``task.toml`` beside the solution, which must describe it
(:func:`check_task_matches`). Pushes (``--push T0:DUR:INDEX:VALUE``, :func:`parse_push`) add to
one state derivative over a time window.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .checks import not_allowed
from .errors import InputError


def load_task(d: Path, name: str = "solution"):
    from .config import build, load_toml
    from .io import load
    sol = load(d, name=name)
    task = d / "task.toml"
    if not task.exists():
        raise InputError(f"{task}: no task description: folders written by 'stiffopt solve' "
                         f"or 'stiffopt reproduce swing' have one; write one (see "
                         f"stiffopt.config) to re-simulate this solution")
    prob, _, _ = build(load_toml(task))
    params = dict(prob.params)
    if "u2" in params and isinstance(sol.params, dict) and "u2" in sol.params:
        params["u2"] = float(np.asarray(sol.params["u2"]))
    prob = prob.replace(params=params)
    check_task_matches(task, prob, sol)
    return prob, sol


def check_task_matches(task, prob, sol):
    """Refuse (exit 2) a ``task.toml`` that does not describe the saved solution beside it:
    another grid, state or control size, or other numbers (a task file copied from another
    folder re-simulated the solution on another robot without a word)."""
    import jax

    steps = [int(ph.num_steps) for ph in prob.phases]
    got = [len(u) for u in sol.u]
    if got != steps or sol.x[0].shape[1] != prob.state_dim or \
            np.shape(sol.u[0])[1:] != (prob.control_dim,):
        raise InputError(f"{task}: does not describe the solution beside it: the task has "
                         f"{steps} steps per phase, {prob.state_dim} states and "
                         f"{prob.control_dim} controls, the solution {got} steps, "
                         f"{sol.x[0].shape[1]} states and {np.shape(sol.u[0])[1]} controls")
    if isinstance(sol.params, dict) and sol.params and isinstance(prob.params, dict):
        def flat(v):        # a saved NamedTuple is the array of its fields, in order
            leaves = jax.tree_util.tree_leaves(v)
            return np.concatenate([np.ravel(np.asarray(x, dtype=float)) for x in leaves]) \
                if leaves else np.zeros(0)
        keys = sorted(set(prob.params) | set(sol.params))
        differ = [k for k in keys if k not in prob.params or k not in sol.params or
                  flat(prob.params[k]).shape != flat(sol.params[k]).shape or
                  not np.allclose(flat(prob.params[k]), flat(sol.params[k]), rtol=1e-12,
                                  atol=0.0)]
        if differ:
            raise InputError(f"{task}: does not describe the solution beside it: its "
                             f"parameters differ in {', '.join(map(str, differ))}")


def parse_push(s):
    try:
        t0, dur, idx, val = s.split(":")
        t0, dur, idx, val = float(t0), float(dur), int(idx), float(val)
    except ValueError:
        raise not_allowed("--push", s, "T0:DUR:INDEX:VALUE", InputError) from None
    # a push that would never act (a negative or NaN time) is refused, not recorded
    if not (np.isfinite(t0) and t0 >= 0 and np.isfinite(dur) and dur > 0 and np.isfinite(val)):
        raise not_allowed("--push", s, "T0:DUR:INDEX:VALUE with T0 >= 0, DUR > 0 and a finite "
                          "VALUE", InputError)
    return t0, dur, idx, val


def cmd_simulate(a):
    from . import plots
    from .problems import brachiation as bx
    from .io import check_writable, write_json
    from .simulate import replay
    d = Path(a.dir)
    # flags that the chosen simulation would ignore are refused, not dropped
    if a.mpc and (a.event_based or a.feedback):
        raise InputError("--mpc: runs its own controller and grasp; not allowed with "
                         + " or ".join(f for f, on in (("--event-based", a.event_based),
                                                       ("--feedback", a.feedback)) if on))
    if a.grasp_radius is not None and not a.event_based:
        raise InputError("--grasp-radius: only with --event-based (the planned-time replay "
                         "and --mpc do not use it)")
    prob, sol = load_task(d, getattr(a, "name", "solution"))
    out = Path(a.out) if a.out else d
    check_writable(out, "--out" if a.out else "DIR")
    pushes = [parse_push(s) for s in a.push]
    for _, _, idx, _ in pushes:
        if not 0 <= idx < prob.state_dim:
            raise InputError(f"--push: state index {idx} is not allowed: expected 0..{prob.state_dim - 1}")

    def dist(t, x):
        dx = np.zeros(prob.state_dim)
        for t0, dur, idx, val in pushes:
            if t0 <= t <= t0 + dur:
                dx[idx] += val
        return dx
    from .experiments.robustness_brachiation import SWING_HORIZON
    # what each mode simulates (the MPC's run to SWING_HORIZON T: a push after T was refused)
    horizon = (1.5 if a.event_based else SWING_HORIZON if a.mpc else 1.0) * sol.final_time
    for s, (t0, *_) in zip(a.push, pushes):
        if t0 >= horizon:
            raise InputError(f"--push: {s!r} is not allowed: it starts at or after the end of "
                             f"the simulated movement ({horizon:.4g} s), so it would never act")
    if a.mpc:
        return _simulate_mpc(a, prob, sol, dist if pushes else None, out, pushes)
    if a.event_based:
        return _simulate_event_based(a, prob, sol, dist if pushes else None, out, pushes)
    rep = replay(prob, sol, feedback=a.feedback, disturbance=dist if pushes else None,
                 params=prob.params)
    err = bx.gripper_error(rep.x[-1][-1], prob)
    write_json(out / "simulate.json", {"feedback": a.feedback, "pushes": pushes,
                                     "final_error_m": err, "cost": rep.cost})
    fig = plots.plt.figure(figsize=(7, 4))
    ax = fig.add_subplot(111)
    for j in range(len(sol.x)):
        ax.plot(sol.t[j], sol.x[j][:, 0], color="0.6", lw=1, label="plan" if j == 0 else None)
        ax.plot(sol.t[j], sol.x[j][:, 1], color="0.6", lw=1, ls="--")
        ax.plot(rep.t[j], rep.x[j][:, 0], color="C0", lw=2, label="q1 simulated" if j == 0
                else None)
        ax.plot(rep.t[j], rep.x[j][:, 1], color="C1", lw=2, label="q2 simulated" if j == 0
                else None)
    for k, (t0, dur, idx, val) in enumerate(pushes):
        ax.axvspan(t0, t0 + dur, color="C3", alpha=0.2,
                   label=f"push: {val:+g} on dx[{idx}]/dt" if k == 0 else None)
    ax.legend(fontsize=8, loc="best")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("q1, q2 [rad]")
    ax.set_title(f"replay ({'feedback' if a.feedback else 'open loop'}): final error {err:.4f} m")
    plots.save(fig, out / "simulate.png")
    if not a.quiet:
        print(f"final gripper error {err:.4f} m, replayed cost {rep.cost:.4f}; "
              f"wrote {out / 'simulate.json'} and {out / 'simulate.png'}")
    return 0


def _simulate_event_based(a, prob, sol, dist, out, pushes=()):
    """Grasp when the gripper enters the radius around the bar (state-triggered)."""
    import jax.numpy as jnp

    from .problems import brachiation as bx
    from .hybrid import initial_state
    from .io import write_json
    from .simulate import EventPhase, simulate_events
    if a.grasp_radius is None:
        a.grasp_radius = 0.01
    if not (0 < a.grasp_radius < 0.2):
        raise not_allowed("--grasp-radius", a.grasp_radius, "0 < r < 0.2 m", InputError)
    p = prob.params

    def guard(x, q):
        e = bx.gripper_offset(x, q["robot"], q["target"])
        return jnp.sqrt(e @ e) - a.grasp_radius

    lo, hi = prob.bounds()
    dt = float(sol.t[0][1] - sol.t[0][0])

    def policy(j, t, x):
        if a.feedback:
            return sol.policy(0, t, x, bounds=(lo, hi))
        k = min(int(t / dt + 1e-9), len(sol.u[0]) - 1)
        return sol.u[0][k]
    x0 = np.asarray(initial_state(prob, prob.data()), dtype=float)
    sim = simulate_events([EventPhase(prob.phases[0].dynamics, guard, -1.0, None)], x0, policy, p,
                          t_end=1.5 * sol.final_time, max_events=1, control_dt=dt,
                          disturbance=(lambda t, x, j: dist(t, x)) if dist else None)
    grasped = len(sim["events"]) > 0
    t_grasp = sim["events"][0][0] if grasped else None
    err = bx.gripper_error(sim["x"][-1], prob)
    # without a grasp the last state is 1.5 T in: the closest approach says how near it came
    closest = float(min(bx.gripper_error(x, prob) for x in sim["x"]))
    write_json(out / "simulate_event_based.json", {"grasped": grasped, "t_grasp": t_grasp,
                                                 "planned_T": sol.final_time, "error_m": err,
                                                 "closest_m": closest,
                                                 "feedback": a.feedback,
                                                 "pushes": [list(p) for p in pushes]})
    if not a.quiet:
        print(f"{'grasped' if grasped else 'no grasp'}"
              + (f" at t = {t_grasp:.4f} s (planned {sol.final_time:.4f} s)" if grasped else
                 f" within {1.5 * sol.final_time:.3f} s (closest {closest:.4f} m)")
              + f"; wrote {out / 'simulate_event_based.json'}")
    return 0


def _simulate_mpc(a, prob, sol, dist, out, pushes=()):
    from .problems import brachiation as bx
    from .experiments.robustness_brachiation import swing_run
    from .io import write_json
    from .mpc import MPCController, MPCOptions
    if prob.num_phases != 1 or prob.initial_state is not None:
        raise InputError("--mpc: expected a variable-stiffness single swing (stiffopt solve "
                         "brachiation without --fixed-stiffness)")
    from .driver import progress_bars
    ctrl = MPCController(prob, sol, MPCOptions(replan_period=0.1, solver=bx.SOLVER_OPTIONS))
    with progress_bars(False):      # the re-plans' inner solves are no progress to show
        run = swing_run(prob, sol, ctrl, prob.params,
                        disturbance=(lambda t, x, j: dist(t, x)) if dist else None)
    res = {**run, "pushes": [list(p) for p in pushes], "replan_ms": ctrl.timing(),
           # a cold controller: the first re-plans compile (the studies warm up first)
           "replan_ms_note": "includes the compilation of the first re-plans (a cold "
                             "controller; stiffopt reproduce robustness times warm ones)",
           "status": ctrl.status}
    write_json(out / "simulate_mpc.json", res)
    if not a.quiet:
        print(("grasped at t = %.4f s" % run["t_grasp"] if run["grasped"] else "no grasp")
              + f" (planned {run['planned_T']:.4f} s); {ctrl.status} (first re-plan "
              f"compiles); wrote {out / 'simulate_mpc.json'}")
    return 0
