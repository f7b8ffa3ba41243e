"""The benchmark suite beyond the paper: stiffopt, untuned, against its peers.

Every problem (:mod:`suite.problems`, :mod:`suite.swing`) is solved by stiffopt with its
default options (``stiffopt.solve`` for fixed times, ``stiffopt.solve_spatiotemporal`` for
free ones) and by each peer that applies (CasADi + IPOPT always; Crocoddyl on fixed-time
single-phase problems; trajax on those without bounds), on the same discretization, cost
and initial guess. Per solver: status, iterations, wall time (after compilation, median of
``--repeats``; IPOPT's after CasADi's setup, its NLP built once and re-solved from the same
guess: before session 36 each repeat built it anew, which counted CasADi's construction of
the solver's functions in IPOPT's time and none of stiffopt's compilation), J and durations; for stiffopt also the compile time and its time to reach
each peer's final J within 0.5 % (from its per-iteration history: the wall time times the
fraction of its iLQR iterations done when the cost first got there; "never" if it did not).

Ratios: ``time`` = peer time / stiffopt time (> 1: stiffopt faster), ``J`` = stiffopt J /
peer J (> 1: stiffopt worse).

Besides the default row, each problem is also solved with Tassa's state-space
regularization instead of the control-space one (:data:`STATE_REG`, row ``stiffopt
reg_state``; ``--no-state-reg`` skips it), timed the same way and compared with the best
peer: not a default (on most problems it needs more iterations, measured in
docs/findings.md), but what a user should try where a solve creeps with damped steps.

    python -m suite.run [--quick] [--out DIR] [--trajax-src PATH] [--update-results]
    stiffopt bench --suite [--quick]       (the same, from the command line)

Writes ``DIR/suite.json`` and ``DIR/suite.md``; ``--update-results`` also replaces the suite
section of ``benchmarks/RESULTS.md``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import stiffopt as so  # noqa: E402

from suite import peers, problems, swing  # noqa: E402
from stiffopt.io import atomic_write

REACH = 0.005
MARK_BEGIN, MARK_END = "<!-- suite:begin -->", "<!-- suite:end -->"


STATE_REG = so.ILQROptions(reg_control=0.0, reg_state=1.0)
r"""The alternative options of the ``stiffopt reg_state`` rows: :math:`\mu B^T B` in
:math:`Q_{uu}` and :math:`\mu B^T A` in :math:`Q_{ux}` (equivalent to :math:`V_{xx} + \mu
I`), so that a large :math:`\mu` keeps the feedback gains of an unstable system instead of
shrinking them to an open-loop step (the acrobot's swing-up, session 20)."""


def solve_stiffopt(problem, guess, free_time, options=None):
    if free_time:
        return so.solve_spatiotemporal(problem, guess, progress=False, options=options)
    return so.solve(problem, guess, options=options)


def time_to_reach(sol, wall, J_peer):
    """stiffopt's time to first reach ``J_peer`` (within :data:`REACH`), from its history:
    ``wall`` times the fraction of iLQR iterations done then (None: never reached)."""
    target = J_peer + REACH * abs(J_peer)
    total = max(sol.iterations, 1)
    for h in sol.history:
        done = h.get("inner_iterations", h.get("iteration"))
        if h["cost"] <= target:
            return wall * done / total
    return None


def run_ours(name, problem, guess, free_time, repeats, options=None, label="stiffopt"):
    t0 = time.perf_counter()
    sol = solve_stiffopt(problem, guess, free_time, options)
    first = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = solve_stiffopt(problem, guess, free_time, options)
        walls.append(time.perf_counter() - t0)
    wall = float(np.median(walls))
    return sol, {"problem": name, "solver": label, "status": sol.status.name,
                 "iterations": int(sol.iterations), "solve_s": wall,
                 "compile_s": max(first - wall, 0.0), "J": float(sol.cost),
                 "durations": np.asarray(sol.durations).tolist(),
                 "outer_iterations": sol.info.get("outer_iterations")}


def _peer_row(name, peer, r):
    return {"problem": name, "solver": peer, **r}


def cases(quick):
    """``(name, stiffopt problem, guess, free_time, {peer: callable() -> dict})``."""
    out = []
    for sp in problems.all_problems(small=quick):
        fns = {"ipopt": lambda sp=sp: peers_ipopt(sp)}
        if "crocoddyl" in sp.peers():
            fns["crocoddyl"] = lambda sp=sp: peers.solve_crocoddyl(sp, repeats=REPEATS[0])
        if "trajax" in sp.peers():
            fns["trajax"] = lambda sp=sp: peers.solve_trajax(sp, TRAJAX[0], repeats=REPEATS[0])
        out.append((sp.name, sp.stiffopt_problem(), sp.guess, sp.free_time, fns))
    N = 100 if quick else 400
    for ds, dt in (swing.TASKS[:2] if quick else swing.TASKS):
        out.append((swing.task_name(ds, dt, N), swing.stiffopt_problem(ds, dt, N), swing.GUESS,
                    True, {"ipopt": lambda ds=ds, dt=dt: swing.solve_ipopt(ds, dt, N,
                                                                          REPEATS[0])}))
    return out


REPEATS = [3]
TRAJAX = [None]


def peers_ipopt(sp):
    """IPOPT's solve: built once, timed over ``REPEATS`` re-solves from the same guess (its
    setup, CasADi's counterpart of stiffopt's compilation, in ``first_s``)."""
    from suite import ipopt
    return ipopt.solve(sp, repeats=REPEATS[0])


def compare(ours, sol, rows):
    """Ratios of stiffopt's row to each peer row (in place)."""
    for r in rows:
        r.setdefault("durations", ours["durations"])     # fixed-time peers
        r["time_ratio"] = r["solve_s"] / ours["solve_s"]
        r["J_ratio"] = ours["J"] / r["J"] if r["J"] else None
        r["ours_time_to_peer_J_s"] = time_to_reach(sol, ours["solve_s"], r["J"])


MULTISTARTS = 8


def _finite_J(r):
    return r["J"] is not None and np.isfinite(r["J"])


def _best_peer(peer_rows):
    """The peer row with the lowest finite J (``None`` if none has one)."""
    good = [r for r in peer_rows if _finite_J(r)]
    return min(good, key=lambda r: r["J"]) if good else None


def multistart_row(name, prob, guess, peer_rows):
    """Where stiffopt's J is more than 0.5 % above a peer's: ``solve_multistart`` with
    :data:`MULTISTARTS` log-spaced starts (one timed run; compiled code already warm), its
    J and time against the best peer."""
    best = _best_peer(peer_rows)
    if best is None or not any((r.get("J_ratio") or 0) > 1 + REACH for r in peer_rows
                               if _finite_J(r)):
        return []
    t0 = time.perf_counter()
    res = so.solve_multistart(prob, MULTISTARTS, guess)
    wall = time.perf_counter() - t0
    b = res.best
    return [{"problem": name, "solver": f"stiffopt multistart {MULTISTARTS}",
             "status": b.status.name, "iterations": int(b.iterations), "solve_s": wall,
             "J": float(b.cost), "durations": np.asarray(b.durations).tolist(),
             "optima": [[o.cost, o.durations.tolist(), o.status.name] for o in res.optima],
             "vs": best["solver"], "time_ratio": best["solve_s"] / wall,
             "J_ratio": float(b.cost) / best["J"]}]


def state_reg_row(name, prob, guess, free, ours, peer_rows):
    """The problem solved with :data:`STATE_REG` (timed as the default row), against the
    best peer (``time_ratio``, ``J_ratio``) and the default row (``default_time_ratio``:
    default time / this time; ``default_J_ratio``: this J / default J)."""
    _, r = run_ours(name, prob, guess, free, REPEATS[0], STATE_REG, "stiffopt reg_state")
    r["default_time_ratio"] = ours["solve_s"] / r["solve_s"]
    r["default_J_ratio"] = r["J"] / ours["J"] if ours["J"] else None
    r["default_iterations"] = ours["iterations"]
    best = _best_peer(peer_rows)
    if best is not None:
        r.update(vs=best["solver"], time_ratio=best["solve_s"] / r["solve_s"],
                 J_ratio=r["J"] / best["J"] if best["J"] else None)
    return [r]


def _f(v, spec=".4g"):
    if v is None:
        return "-"
    return format(v, spec) if isinstance(v, (float, int)) else str(v)


HEAD = ("| problem | solver | status | iter | time [s] | J | durations [s] | peer/ours time "
        "| ours/peer J | ours to peer J [s] |")


def table(rows):
    out = [HEAD, "|" + "---|" * 10]
    for r in rows:
        out.append(f"| {r['problem']} | {r['solver']} | {r['status']} | {r['iterations']} | "
                   f"{_f(r['solve_s'], '.3g')} | {_f(r['J'], '.6g')} | "
                   + " ".join(f"{d:.3f}" for d in r["durations"]) + " | "
                   f"{_f(r.get('time_ratio'), '.3g')} | {_f(r.get('J_ratio'), '.4f')} | "
                   + ("never" if not r["solver"].startswith("stiffopt")
                      and r.get("time_ratio") is not None
                      and r.get("ours_time_to_peer_J_s") is None
                      else _f(r.get("ours_time_to_peer_J_s"), '.3g')) + " |")
    return out


def summary(rows):
    """Per peer comparison, slowest (smallest time ratio) first."""
    pr = [r for r in rows if not r["solver"].startswith("stiffopt")]
    # (the stiffopt rows other than the default have their own sections below)
    pr.sort(key=lambda r: r["time_ratio"])
    worst_J = sorted(pr, key=lambda r: -(r["J_ratio"] or 0))
    ours = [r for r in rows if r["solver"] == "stiffopt"]
    lines = ["Slowest first (peer time / stiffopt time):", ""]
    lines += [f"- {r['problem']} vs {r['solver']}: {r['time_ratio']:.3g}x, J ratio "
              f"{_f(r['J_ratio'], '.4f')}" for r in pr]
    lines += ["", "Worst J first (stiffopt J / peer J):", ""]
    lines += [f"- {r['problem']} vs {r['solver']}: {_f(r['J_ratio'], '.4f')}" for r in worst_J]
    bad = [f"{r['problem']} ({r['status']}, {r['iterations']} iterations)" for r in ours
           if r["status"] != "CONVERGED"]
    sr = [r for r in rows if r["solver"] == "stiffopt reg_state"]
    if sr:
        lines += ["", "State-space regularization (`reg_control = 0, reg_state = 1`) against "
                  "the default, slowest first (default time / its time; iterations default -> "
                  "it; its J / default J; its status):", ""]
        lines += [f"- {r['problem']}: {r['default_time_ratio']:.3g}x, {r['default_iterations']}"
                  f" -> {r['iterations']} iterations, J ratio {_f(r['default_J_ratio'], '.4f')}"
                  f", {r['status']}"
                  for r in sorted(sr, key=lambda r: r["default_time_ratio"])]
    ms = [r for r in rows if r["solver"].startswith("stiffopt multistart")]
    lines += ["", f"Multi-start ({MULTISTARTS} starts) where a peer's J was more than 0.5 % "
              "lower (J and time against the best peer):", ""]
    lines += [f"- {r['problem']}: J ratio {r['J_ratio']:.4f} vs {r['vs']}, time ratio "
              f"{r['time_ratio']:.3g}, {len(r['optima'])} distinct optima, {r['status']}"
              for r in ms] or ["- none needed"]
    lines += ["", "stiffopt not CONVERGED: " + (", ".join(bad) if bad else "none")]
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, 2 swing tasks, 1 run")
    ap.add_argument("--out", default="bench")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--trajax-src", default=None, help=f"trajax source (or ${peers.TRAJAX_ENV})")
    ap.add_argument("--no-multistart", dest="multistart", action="store_false",
                    help="skip the multi-start rows (free-time problems a peer beat)")
    ap.add_argument("--no-state-reg", dest="state_reg", action="store_false",
                    help="skip the rows with the state-space regularization (STATE_REG)")
    ap.add_argument("--only", nargs="*", default=None, help="problem names to run")
    ap.add_argument("--update-results", action="store_true",
                    help="replace the suite section of benchmarks/RESULTS.md")
    a = ap.parse_args(argv)
    REPEATS[0] = a.repeats or (1 if a.quick else 3)
    TRAJAX[0], note = peers.import_trajax(a.trajax_src)
    notes = [note] if note else []
    have = {}
    for peer, mod in (("ipopt", "casadi"), ("crocoddyl", "crocoddyl")):
        try:
            __import__(mod)
            have[peer] = True
        except ImportError:
            have[peer] = False
            notes.append(f"{mod} not installed (pip install 'stiffopt[bench]'): {peer} skipped")
    have["trajax"] = TRAJAX[0] is not None
    for n in notes:
        print(n)
    rows = []
    for name, prob, guess, free, fns in cases(a.quick):
        if a.only and name not in a.only:
            continue
        sol, ours = run_ours(name, prob, guess, free, REPEATS[0])
        peer_rows = [_peer_row(name, pn, fn()) for pn, fn in fns.items() if have[pn]]
        compare(ours, sol, peer_rows)
        extra = multistart_row(name, prob, guess, peer_rows) if free and a.multistart else []
        if a.state_reg:
            extra = state_reg_row(name, prob, guess, free, ours, peer_rows) + extra
        rows += [ours] + peer_rows + extra
        for line in table([ours] + peer_rows + extra)[2:]:
            print(line, flush=True)
    md = ["## Benchmark suite beyond the paper", "",
          f"`python benchmarks/suite/run.py{' --quick' if a.quick else ''}` "
          f"(`stiffopt bench --suite`), machine: {platform_line()}. stiffopt with default "
          "options (rows `stiffopt reg_state`: the state-space regularization instead, "
          "`reg_control = 0, reg_state = 1`, compared with the best peer; `stiffopt "
          f"multistart {MULTISTARTS}`: {MULTISTARTS} start durations); times after "
          f"compilation, median of {REPEATS[0]} (IPOPT: after CasADi's setup, the NLP built "
          "once and re-solved from the same guess); ratios: peer/ours time (> 1: stiffopt faster), ours/peer J (> 1: "
          "stiffopt worse); 'ours to peer J': stiffopt's time to first reach the peer's J "
          "within 0.5 %.", "", *table(rows), "", *summary(rows), *[f"\nNote: {n}" for n in notes]]
    print("\n".join(summary(rows)))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "suite.json", json.dumps({"machine": platform_line(), "quick": a.quick,
                                                 "repeats": REPEATS[0], "notes": notes,
                                                 "rows": rows}, indent=2))
    atomic_write(out / "suite.md", "\n".join(md) + "\n")
    if a.update_results:
        update_results(md)
    return 0


def platform_line():
    import platform
    return f"{platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores"


def update_results(md):
    path = HERE.parent / "RESULTS.md"
    text = path.read_text() if path.exists() else ""
    block = "\n".join([MARK_BEGIN, *md, MARK_END])
    if MARK_BEGIN in text and MARK_END in text:
        text = text[:text.index(MARK_BEGIN)] + block + text[text.index(MARK_END) + len(MARK_END):]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    atomic_write(path, text)


if __name__ == "__main__":
    sys.exit(main())
