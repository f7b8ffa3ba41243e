r"""Tutorial: re-planning with MPC -- a push that the time-indexed feedback law cannot absorb.

A unit mass on a line must reach ``x = 1`` at rest, its force bounded by ``|u| <= 1``, the
final time free (cost ``w T``). Late in the movement a push sends it backwards. The plan's
feedback law (eq. 27) is indexed by time: it still ends the movement at the planned ``T``,
and with the bounded force there is not enough time left to come back. An
:class:`stiffopt.MPCController` re-plans the rest of the movement -- its controls *and* its
remaining duration -- every ``--period`` seconds from the measured state; the re-plans
lengthen the movement and the mass arrives.

    state x = (position [m], velocity [m/s]), control u = (force [N],), |u| <= 1
    x'' = u,   J = r int u^2 dt + qf |x(T) - (1, 0)|^2 + w T

RK4 is exact for the double integrator under a zero-order hold, so the plan is the motion. The simulation is exact for a zero-order hold at 1 kHz (the double integrator's
closed-form step); the movement ends where the active plan ends it
(``MPCController.phase_end``). Sampled at 1 kHz, the law of eq. 27 compares the state with
the plan's state at the *start* of the current step (``Solution.policy``), so even without
a push it corrects the motion within each step: its final error is 3.8 cm at N = 20 and
2.3 cm (in velocity) at N = 40, hence the tolerance of 5 cm.

Run:  python examples/mpc_push.py [--quick] [--out DIR] [--period S]
"""
import argparse
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import stiffopt as so

# --8<-- [start:model]
TARGET = np.array([1.0, 0.0])
TOL = 0.05          # success: |position error| and |velocity| below 5 cm, 5 cm/s


def dynamics(x, u, p):
    return jnp.array([x[1], u[0]])


def effort(x, u, p):
    return p["r"] * u[0] ** 2


def arrive(x, p):
    e = x - p["target"]
    return p["qf"] * (e @ e)


def time_cost(d, p):
    return p["w"] * jnp.sum(d)


def make_problem(N=40, T=2.0):
    return so.HybridProblem([so.Phase(dynamics, effort, N, T, name="reach")], [], arrive,
                            state_dim=2, control_dim=1, x0=np.zeros(2),
                            params={"r": 0.1, "qf": 1000.0, "w": 0.5,
                                    "target": jnp.asarray(TARGET)},
                            u_min=-1.0, u_max=1.0, duration_cost=time_cost, integrator="rk4")
# --8<-- [end:model]


# --8<-- [start:simulate]
def simulate(policy, end_of, push_t, push_dv, dt=1e-3, t_max=8.0):
    """Zero-order hold at ``dt`` (exact for x'' = u) with a velocity kick ``push_dv`` at
    ``push_t``; the movement ends at ``end_of()`` [s] (asked again at every sample: a
    re-plan may move it). Returns times ``(n,)``, states ``(n, 2)``, controls ``(n-1,)``."""
    x, t, pushed = np.zeros(2), 0.0, False
    ts, xs, us = [0.0], [x.copy()], []
    while t < min(end_of(), t_max) - 1e-12:
        if not pushed and t >= push_t:
            x[1] += push_dv
            pushed = True
        u = float(np.asarray(policy(0, t, x))[0])
        h = min(dt, end_of() - t)
        x = np.array([x[0] + h * x[1] + 0.5 * h * h * u, x[1] + h * u])
        t += h
        ts.append(t), xs.append(x.copy()), us.append(u)
    return np.array(ts), np.array(xs), np.array(us)
# --8<-- [end:simulate]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarse grid and re-plans (for CI)")
    ap.add_argument("--out", default="examples/out", help="folder for the figure")
    ap.add_argument("--period", type=float, default=None,
                    help="re-plan period [s] (default 0.2)")
    a = ap.parse_args(argv)
    period = 0.2 if a.period is None else a.period
    # --8<-- [start:plan]
    problem = make_problem(N=20 if a.quick else 40)
    plan = so.solve_spatiotemporal(problem, np.zeros(1),
                                   temporal=so.TemporalOptions(tol=1e-6))
    T = plan.final_time
    push = (0.6 * T, -0.8)       # a push backwards at 60 % of the movement: -0.8 m/s
    # --8<-- [end:plan]
    print(plan)
    # --8<-- [start:feedback]
    fb = lambda j, t, x: np.clip(plan.policy(j, t, x), -1.0, 1.0)  # noqa: E731
    t_fb, x_fb, u_fb = simulate(fb, lambda: T, *push)
    # --8<-- [end:feedback]
    # --8<-- [start:mpc]
    ctrl = so.MPCController(problem, plan, so.MPCOptions(max_iter=30, max_outer=10,
                                                         replan_period=period))
    ctrl.warmup()                         # compile the re-plan once (timings: compiled code)
    t0 = time.perf_counter()
    t_mpc, x_mpc, u_mpc = simulate(ctrl.policy, lambda: ctrl.phase_end(0), *push)
    wall = time.perf_counter() - t0
    # --8<-- [end:mpc]
    timing = ctrl.timing()
    err_fb = float(np.abs(x_fb[-1] - TARGET).max())
    err_mpc = float(np.abs(x_mpc[-1] - TARGET).max())
    t_nopush, x_nopush, _ = simulate(fb, lambda: T, np.inf, 0.0)
    r = {"status": plan.status.name, "T_plan": T, "push_time": push[0], "push_dv": push[1],
         "final_error_nominal": float(np.abs(x_nopush[-1] - TARGET).max()),
         "final_error_feedback": err_fb, "final_error_mpc": err_mpc,
         "T_feedback": float(t_fb[-1]), "T_mpc": float(t_mpc[-1]),
         "replans": timing["count"], "replan_median_ms": timing["median"],
         "replan_max_ms": timing["max"], "budget_exhausted": timing["budget_exhausted"],
         "simulation_wall_s": wall, "period": period, "tol": TOL}
    print(f"plan: T* = {T:.4f} s; push {push[1]:+.2f} m/s at t = {push[0]:.4f} s")
    print(f"{'':>22} {'x(T) [m]':>9} {'v(T) [m/s]':>10} {'max error':>10} {'T [s]':>7}")
    for name, x, t in (("feedback, no push", x_nopush, t_nopush),
                       ("feedback (time-index)", x_fb, t_fb), ("MPC", x_mpc, t_mpc)):
        print(f"{name:>22} {x[-1, 0]:9.5f} {x[-1, 1]:10.5f} "
              f"{np.abs(x[-1] - TARGET).max():10.5f} {t[-1]:7.4f}")
    print(f"MPC: {ctrl.status}; max {timing['max']:.1f} ms; period {period} s; "
          f"closed loop simulated in {wall:.2f} s")
    out = Path(a.out)
    figure(t_fb, x_fb, u_fb, t_mpc, x_mpc, u_mpc, ctrl, push, T, out / "mpc_push.png")
    print(f"wrote {out / 'mpc_push.png'}")
    return r


def figure(t_fb, x_fb, u_fb, t_mpc, x_mpc, u_mpc, ctrl, push, T, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    for t, x, u, lab, c in ((t_fb, x_fb, u_fb, "time-indexed feedback", "C0"),
                            (t_mpc, x_mpc, u_mpc, "MPC (re-planned)", "C1")):
        ax[0].plot(t, x[:, 0], color=c, lw=2, label=lab)
        ax[1].plot(t, x[:, 1], color=c, lw=2)
        ax[2].plot(t[:-1], u, color=c, lw=1.5)
    ax[0].axhline(TARGET[0], color="0.5", lw=1, ls=":")
    ax[0].set_title("position [m] (target 1 m)")
    ax[1].set_title("velocity [m/s]")
    ax[2].set_title("force u [N] (|u| <= 1)")
    for a_ in ax:
        a_.axvline(push[0], color="C3", lw=1, ls="--")
        a_.axvline(T, color="0.6", lw=1)
        a_.set_xlabel("t [s]")
    for rec in ctrl.replans:
        ax[2].axvline(rec.clock, color="C1", lw=0.5, alpha=0.4)
    ax[0].plot([], [], "--", color="C3", lw=1, label="push")
    ax[0].plot([], [], color="0.6", lw=1, label="planned end T*")
    ax[0].legend(frameon=False, fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
