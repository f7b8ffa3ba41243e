"""Tutorial (c): validate a plan -- continuous replay, event-based switching, model mismatch.

The optimizer plans on a grid, with switches at planned instants, on a nominal model. A
robot runs in continuous time, switches when its foot actually touches the ground, and is
not the nominal model. This script checks the hop of ``hopping_point_mass.py`` three ways:

1. ``stiffopt.simulate.replay``: the plan's commands (open loop, then the feedback law) on
   the continuous dynamics with an adaptive integrator, switching at the planned times.
2. ``stiffopt.simulate.simulate_events``: state-triggered -- touchdown and liftoff when
   ``z`` crosses 0, the end at the apex (``vz`` crosses 0); each phase's time-indexed
   feedback law restarts at its event.
3. ``stiffopt.montecarlo.perturbed_rollouts``: 200 models whose impact restitution ``e``
   and mass ``m`` are off by up to 10 %, open loop and feedback, time-based and
   state-triggered, all in one ``vmap``-ed program. A hop succeeds when its apex is within
   2 cm of the target height.

Run:  python examples/validate_hop.py [--quick] [--out DIR]
"""
import argparse
import time
from pathlib import Path

import numpy as np

from stiffopt.montecarlo import perturbed_rollouts, sample_parameters, success_rate
from stiffopt.simulate import EventPhase, replay, simulate_events

import hopping_point_mass as hop

SPREAD = {"e": 0.1, "m": 0.1}
TOL = 0.02          # apex height tolerance [m]


# --8<-- [start:events]
def event_based(problem, sol, feedback=True, params=None):
    """One state-triggered hop on the continuous model (``solve_ivp`` events), with the
    problem's parameters or ``params``."""
    lo, hi = problem.bounds()
    phases = [EventPhase(hop.flight, lambda x, p: x[1], -1.0, hop.touchdown),
              EventPhase(hop.stance, lambda x, p: x[1], +1.0, None),
              EventPhase(hop.flight, lambda x, p: x[3], -1.0, None)]
    dts = [float(t[1] - t[0]) for t in sol.t]

    def policy(j, t, x):
        if feedback:
            return np.clip(sol.policy(j, t, x), lo, hi)
        return sol.u[j][min(int(t / dts[j] + 1e-9), len(sol.u[j]) - 1)]

    return simulate_events(phases, problem.x0, policy, params or problem.params, max_events=3,
                           t_end=2 * sol.final_time, control_dt=dts,
                           arm_after=[0.0, 0.5 * sol.durations[1], 0.0])
# --8<-- [end:events]


# --8<-- [start:mismatch]
# guards of perturbed_rollouts: the phase ends when g crosses zero upwards
def _falls_below_ground(x, p):
    return -x[1]


def _rises_above_ground(x, p):
    return x[1]


def _at_apex(x, p):
    return -x[3]


GUARDS = (_falls_below_ground, _rises_above_ground, _at_apex)


def mismatch(problem, sol, samples, seed=0):
    """Success rates of the four controllers on ``samples`` perturbed models."""
    batch, _ = sample_parameters(problem.params, SPREAD, samples, seed=seed)
    H1 = problem.params["H1"]
    rates, errors = {}, {}
    for guards, switching in ((None, "time-based"), (GUARDS, "state-triggered")):
        for fb in (False, True):
            ends = perturbed_rollouts(problem, sol, batch, feedback=fb, guards=guards,
                                      max_extra=0 if guards is None else 20, substeps=4)
            err = np.abs(ends[:, 2, 1] - H1)          # apex height error, (B,)
            name = f"{'feedback' if fb else 'open loop'}, {switching}"
            rates[name], errors[name] = success_rate(err[:, None], TOL), err
    return rates, errors
# --8<-- [end:mismatch]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarse grid, 32 samples (for CI)")
    ap.add_argument("--out", default="examples/out", help="folder for the figure")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    problem, sol = hop.solve(a.quick)
    H1 = problem.params["H1"]
    results = {"planned_apex": float(sol.x[2][-1][1])}
    for fb in (False, True):
        rep = replay(problem, sol, feedback=fb)
        results[f"replay_apex_{'feedback' if fb else 'open_loop'}"] = float(rep.x[2][-1][1])
    sim = event_based(problem, sol)
    results["event_times"] = [t for t, _ in sim["events"]]
    results["planned_times"] = np.cumsum(sol.durations).tolist()
    results["event_apex"] = float(sim["x"][-1][1])
    off = {**problem.params, "e": 0.9 * problem.params["e"], "m": 1.1 * problem.params["m"]}
    sims = {fb: event_based(problem, sol, feedback=fb, params=off) for fb in (False, True)}
    for fb, s in sims.items():
        results[f"mismatched_event_apex_{'feedback' if fb else 'open_loop'}"] = float(
            s["x"][-1][1])
    rates, errors = mismatch(problem, sol, 32 if a.quick else 200)
    results["success_rates"] = rates
    results["time_s"] = time.perf_counter() - t0
    print(f"apex height: planned {results['planned_apex']:.4f} m, replayed open loop "
          f"{results['replay_apex_open_loop']:.4f} m, replayed feedback "
          f"{results['replay_apex_feedback']:.4f} m, event-based feedback "
          f"{results['event_apex']:.4f} m (target {H1} m)")
    print("switch times [s]: planned " + ", ".join(f"{t:.4f}" for t in results["planned_times"])
          + "; event-based " + ", ".join(f"{t:.4f}" for t in results["event_times"]))
    print(f"event-based on a model with e -10 %, m +10 %: apex open loop "
          f"{results['mismatched_event_apex_open_loop']:.4f} m, feedback "
          f"{results['mismatched_event_apex_feedback']:.4f} m")
    print(f"model mismatch (e, m within +-10 %, {len(next(iter(errors.values())))} samples): "
          f"apex within {100 * TOL:.0f} cm")
    for k, v in rates.items():
        print(f"  {k:>28}: {100 * v:5.1f} %  (median error {1e3 * np.median(errors[k]):.1f} mm)")
    print(f"total time {results['time_s']:.1f} s")
    out = Path(a.out)
    figure(sol, sims, errors, H1, out / "validate_hop.png")
    print(f"wrote {out / 'validate_hop.png'}")
    return results


def figure(sol, sims, errors, H1, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(12, 3.6))
    t, x = np.concatenate(sol.t), np.concatenate(sol.x)
    ax[0].plot(t, x[:, 1], color="0.6", lw=4, label="plan")
    for fb, c in ((False, "C0"), (True, "C1")):
        sim = sims[fb]
        ax[0].plot(sim["t"], sim["x"][:, 1], c, lw=1.5,
                   label=f"event-based, {'feedback' if fb else 'open loop'}")
        for te, _ in sim["events"]:
            ax[0].axvline(te, color=c, ls=":", lw=1)
    ax[0].axhline(H1, color="C3", ls="--", lw=1, label="target apex")
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("z [m]")
    ax[0].legend(frameon=False, fontsize=8)
    ax[0].set_title("e -10 %, m +10 %: plan vs state-triggered runs")
    bins = np.logspace(-5, 0, 41)
    for k, e in errors.items():
        ax[1].hist(np.clip(e, 1e-5, 1.0), bins=bins, histtype="step", lw=1.5, label=k)
    ax[1].axvline(TOL, color="k", ls="--", lw=1)
    ax[1].set_xscale("log")
    ax[1].set_xlabel("apex height error [m] (dashed: 2 cm)")
    ax[1].set_ylabel("samples")
    ax[1].legend(frameon=False, fontsize=8)
    ax[1].set_title("e and m off by up to 10 %")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
