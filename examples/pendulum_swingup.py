"""Tutorial (a): your own robot in about 30 lines -- a pendulum swing-up with free final time.

A pendulum hangs at theta = 0 and must reach the upright theta = pi at rest. The motor's
torque is bounded (it cannot lift the pendulum in one go, so it pumps), and every second
costs ``w``: stiffopt optimizes the torques and the final time T together (Algorithm 1).

Run:  python examples/pendulum_swingup.py [--quick] [--out DIR]
"""
import argparse
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import stiffopt as so

# --8<-- [start:robot]
# -- the robot: a damped pendulum, state x = (theta, theta_dot), control u = (torque,)
PARAMS = {"m": 1.0, "l": 1.0, "g": 9.81, "b": 0.1,   # mass [kg], length [m], damping
          "r": 0.1, "w": 1.0, "Q": 1e4}              # torque weight, cost per second, goal


def dynamics(x, u, p):
    theta, omega = x
    acc = (u[0] - p["b"] * omega - p["m"] * p["g"] * p["l"] * jnp.sin(theta)) \
        / (p["m"] * p["l"] ** 2)
    return jnp.array([omega, acc])


def running_cost(x, u, p):
    return p["r"] * u @ u                                   # effort


def terminal_cost(x, p):
    return p["Q"] * ((x[0] - jnp.pi) ** 2 + x[1] ** 2)     # upright and at rest


def duration_cost(durations, p):
    return p["w"] * jnp.sum(durations)                      # w * T


def make_problem(num_steps=200, T=3.0, u_max=4.0):
    return so.HybridProblem(
        phases=[so.Phase(dynamics, running_cost, num_steps=num_steps, duration=T)],
        transitions=[], terminal_cost=terminal_cost, state_dim=2, control_dim=1,
        x0=np.zeros(2), params=PARAMS, u_min=[-u_max], u_max=[u_max],
        duration_cost=duration_cost, integrator="rk4")
# --8<-- [end:robot]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarse grid (for CI)")
    ap.add_argument("--out", default="examples/out", help="folder for the figure")
    a = ap.parse_args(argv)
    N = 60 if a.quick else 200
    problem = make_problem(num_steps=N)
    t0 = time.perf_counter()
    # --8<-- [start:solve]
    # a small torque as the initial guess: u = 0 is a stationary point of the hanging
    # pendulum (no gradient leaves it), so start off it
    sol = so.solve_spatiotemporal(problem, u_init=np.array([0.5]))
    # --8<-- [end:solve]
    elapsed = time.perf_counter() - t0
    print(sol)
    T = sol.final_time
    theta, omega = sol.x[0][-1]
    # the outer gradient dJ/d(log T) at the optimum: ~0 at a stationary final time
    grad = float(sol.info["gradient"][0])
    # independent check: the fixed-time optimum a little shorter and longer costs more
    side = [so.solve(problem, sol.u, durations=[T * f]).cost for f in (0.97, 1.03)]
    results = {"status": sol.status.name, "T": T, "J": sol.cost, "theta_T": float(theta),
               "omega_T": float(omega), "dJ_dlogT": grad, "J_at_0.97T": side[0],
               "J_at_1.03T": side[1], "solve_time_s": elapsed, "N": N}
    for k, v in results.items():
        print(f"{k:>12} = {v:.6g}" if isinstance(v, float) else f"{k:>12} = {v}")
    out = Path(a.out)
    figure(problem, sol, out / "pendulum_swingup.png")
    print(f"wrote {out / 'pendulum_swingup.png'}")
    return results


def figure(problem, sol, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, x, u = sol.t[0], sol.x[0], sol.u[0]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    ax[0].plot(t, x[:, 0], label=r"$\theta$ [rad]")
    ax[0].plot(t, x[:, 1], label=r"$\dot\theta$ [rad/s]")
    ax[0].axhline(np.pi, color="0.5", ls=":", lw=1)
    ax[0].set_xlabel("t [s]")
    ax[0].legend(frameon=False)
    ax[0].set_title(f"state (T* = {sol.final_time:.3f} s)")
    ax[1].step(t[:-1], u[:, 0], where="post")
    hi = problem.bounds()[1][0]
    for s in (-hi, hi):
        ax[1].axhline(s, color="0.5", ls="--", lw=1)
    ax[1].set_xlabel("t [s]")
    ax[1].set_title("torque u [N m] and its bounds")
    l = problem.params["l"]
    for k in range(0, len(t), max(1, len(t) // 25)):
        px, py = l * np.sin(x[k, 0]), -l * np.cos(x[k, 0])
        c = plt.cm.viridis(k / (len(t) - 1))
        ax[2].plot([0, px], [0, py], color=c, lw=1)
        ax[2].plot(px, py, "o", color=c, ms=4)
    ax[2].set_aspect("equal")
    ax[2].set_xlim(-1.2, 1.2)
    ax[2].set_ylim(-1.2, 1.2)
    ax[2].set_title("snapshots (dark: start, yellow: end)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
