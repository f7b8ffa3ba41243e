r"""Tutorial (b): a hybrid movement with an impact -- one hop of a point mass.

A point mass on a massless leg falls from rest at height ``H0`` (phase 0, flight), touches
down with an impact that keeps a fraction ``e`` of its downward speed (the reset map), pushes
off with the leg force ``u`` (phase 1, stance) and flies up to rest at the apex height
``H1`` (phase 2, flight). Heights are measured from the touchdown height: in stance
``z < 0`` is the leg's compression. A horizontal speed ``vx`` is carried along.

    state x = (px, z, vx, vz), control u = (leg force [N],), acting in stance only

    fall:    z'' = -g               touchdown (z = 0): via cost Q z^2, reset vz -> e vz
    stance:  z'' = u/m - g          liftoff   (z = 0): via cost Q z^2
    flight:  z'' = -g               apex: terminal cost Q ((z - H1)^2 + vz^2)

    cost J = sum of via and terminal costs + r * integral of u^2 over the stance

All three phase durations are free. Their optimum is known in closed form (up to the
penalties' O(1/Q) offsets and the grid's O(dt^2)): the fall lasts ``sqrt(2 H0/g)``, the
final flight ``sqrt(2 H1/g)``; the stance from downward speed ``a = e sqrt(2 g H0)`` to
liftoff speed ``b = sqrt(2 g H1)`` minimizes ``r m^2 (4 (a^2 - a b + b^2)/tau + 2 g (a + b)
+ g^2 tau)`` (the minimum-energy double integrator with gravity), at
``tau* = 2 sqrt(a^2 - a b + b^2) / g``, where ``J* = r m^2 (2 g^2 tau* + 2 g (a + b))``.

Run:  python examples/hopping_point_mass.py [--quick] [--out DIR]
"""
import argparse
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import stiffopt as so

# --8<-- [start:model]
PARAMS = {"m": 1.0, "g": 9.81, "e": 0.7, "H1": 0.6, "r": 0.01, "Q": 1e5}
H0 = 0.5            # drop height [m] (the initial state, not a parameter of the callables)
VX = 0.5            # horizontal speed [m/s]


def flight(x, u, p):
    return jnp.array([x[2], x[3], 0.0, -p["g"]])


def stance(x, u, p):
    return jnp.array([x[2], x[3], 0.0, u[0] / p["m"] - p["g"]])


def effort(x, u, p):
    return p["r"] * u @ u


def touchdown(x, p):
    return x.at[3].multiply(p["e"])          # the impact keeps a fraction e of vz


def on_ground(x, p):
    return p["Q"] * x[1] ** 2                # the switch happens at z = 0


def apex(x, p):
    return p["Q"] * ((x[1] - p["H1"]) ** 2 + x[3] ** 2)


def make_problem(num_steps=(40, 100, 40), durations=(0.25, 0.4, 0.3)):
    Nf, Ns, Na = num_steps
    return so.HybridProblem(
        phases=[so.Phase(flight, effort, Nf, durations[0], name="fall"),
                so.Phase(stance, effort, Ns, durations[1], name="stance"),
                so.Phase(flight, effort, Na, durations[2], name="flight")],
        transitions=[so.Transition(reset=touchdown, via_cost=on_ground),
                     so.Transition(via_cost=on_ground)],
        terminal_cost=apex, state_dim=4, control_dim=1,
        x0=np.array([0.0, H0, VX, 0.0]), params=PARAMS, integrator="rk4")
# --8<-- [end:model]


# --8<-- [start:analytic]
def analytic(p=PARAMS, h0=H0):
    """Closed-form optimal durations ``(3,)`` and cost (see the module docstring)."""
    g, m = p["g"], p["m"]
    a, b = p["e"] * np.sqrt(2 * g * h0), np.sqrt(2 * g * p["H1"])
    tau = 2 * np.sqrt(a * a - a * b + b * b) / g
    durations = np.array([np.sqrt(2 * h0 / g), tau, np.sqrt(2 * p["H1"] / g)])
    return durations, p["r"] * m ** 2 * (2 * g * g * tau + 2 * g * (a + b))
# --8<-- [end:analytic]


def solve(quick=False):
    """The optimal hop: a :class:`stiffopt.Solution` and its problem."""
    problem = make_problem(num_steps=(20, 40, 20) if quick else (40, 100, 40))
    # --8<-- [start:solve]
    m, g = PARAMS["m"], PARAMS["g"]
    # initial guess: the leg holds the weight (u = m g) throughout
    sol = so.solve_spatiotemporal(problem, u_init=np.array([m * g]))
    # --8<-- [end:solve]
    return problem, sol


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarse grid (for CI)")
    ap.add_argument("--out", default="examples/out", help="folder for the figure")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    problem, sol = solve(a.quick)
    elapsed = time.perf_counter() - t0
    print(sol)
    d_exact, J_exact = analytic()
    print(f"{'':>10} {'fall':>9} {'stance':>9} {'flight':>9}   J")
    print(f"{'stiffopt':>10} " + " ".join(f"{v:9.5f}" for v in sol.durations)
          + f"   {sol.cost:.5f}")
    print(f"{'analytic':>10} " + " ".join(f"{v:9.5f}" for v in d_exact) + f"   {J_exact:.5f}")
    x_lo = sol.x[1][-1]
    results = {"status": sol.status.name, "durations": sol.durations.tolist(),
               "analytic_durations": d_exact.tolist(), "J": sol.cost, "J_analytic": J_exact,
               "apex_height": float(sol.x[2][-1][1]), "liftoff_speed": float(x_lo[3]),
               "max_compression": float(-sol.x[1][:, 1].min()), "solve_time_s": elapsed}
    for k in ("apex_height", "liftoff_speed", "max_compression", "solve_time_s"):
        print(f"{k:>16} = {results[k]:.5f}")
    out = Path(a.out)
    figure(sol, d_exact, out / "hopping_point_mass.png")
    print(f"wrote {out / 'hopping_point_mass.png'}")
    return results


def figure(sol, d_exact, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    names = ("fall", "stance", "flight")
    for j in range(3):
        ax[0].plot(sol.x[j][:, 0], sol.x[j][:, 1], lw=2, label=names[j])
        ax[1].plot(sol.t[j], sol.x[j][:, 3], lw=2)
    ax[0].axhline(0.0, color="0.5", lw=1)
    ax[0].set_xlabel("px [m]")
    ax[0].set_ylabel("z [m]")
    ax[0].legend(frameon=False)
    ax[0].set_title("path (z < 0: leg compressed)")
    ax[1].set_xlabel("t [s]")
    ax[1].set_title("vertical speed vz [m/s] (jump at the impact)")
    ax[2].step(sol.t[1][:-1], sol.u[1][:, 0], where="post", color="C1")
    ax[2].set_xlabel("t [s]")
    ax[2].set_title("leg force u [N] in stance")
    T_exact = np.cumsum(d_exact)
    for a_ in ax[1:]:
        for T, Te in zip(np.cumsum(sol.durations), T_exact):
            a_.axvline(Te, color="0.7", lw=4)
            a_.axvline(T, color="C3", ls="--", lw=1)
    ax[2].plot([], [], color="0.7", lw=4, label="analytic switch times")
    ax[2].plot([], [], "--", color="C3", label="optimized")
    ax[2].legend(frameon=False, fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
