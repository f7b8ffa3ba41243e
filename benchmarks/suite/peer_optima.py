"""Compute the peers' optima of the suite's small (CI) problems, once, for tests/test_suite.py.

For each problem of ``suite.problems.all_problems(small=True)`` and the CI swing task, every
peer that applies (IPOPT; trajax and Crocoddyl where they apply and are installed) solves it
from the problem's initial guess; the file keeps each peer's J, durations and status, and
the best J among the peers that reported success.

    python benchmarks/suite/peer_optima.py [--out tests/data/suite_peer_optima.json]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from suite import ipopt, peers, problems, swing  # noqa: E402

CI_SWING = ((0.42, 0.54), 50)
"""The swing task of the CI test: (d_start, d_target), N."""
COMMAND = "PYTHONPATH=. python benchmarks/suite/peer_optima.py"
OK = ("Solve_Succeeded", "converged")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(HERE.parent.parent / "tests" / "data"
                                         / "suite_peer_optima.json"))
    ap.add_argument("--trajax-src", default=None)
    a = ap.parse_args(argv)
    optimizers, note = peers.import_trajax(a.trajax_src)
    out = {"command": COMMAND, "notes": [note] if note else [], "problems": {}}
    for sp in problems.all_problems(small=True):
        res = {"ipopt": ipopt.solve(sp)}
        if "crocoddyl" in sp.peers():
            res["crocoddyl"] = peers.solve_crocoddyl(sp, repeats=1)
        if "trajax" in sp.peers() and optimizers is not None:
            res["trajax"] = peers.solve_trajax(sp, optimizers, repeats=1)
        out["problems"][sp.name] = _entry(res, [p.num_steps for p in sp.phases])
        print(sp.name, {k: (v["J"], v["status"]) for k, v in res.items()}, flush=True)
    (ds, dt), N = CI_SWING
    name = swing.task_name(ds, dt, N)
    out["problems"][name] = _entry({"ipopt": swing.solve_ipopt(ds, dt, N)}, [N])
    out["problems"][name].update(d_start=ds, d_target=dt)
    print(name, out["problems"][name]["best_J"])
    Path(a.out).write_text(json.dumps(out, indent=2) + "\n")


def _entry(res, steps):
    good = {k: v for k, v in res.items() if v["status"] in OK}
    best = min(good, key=lambda k: good[k]["J"]) if good else None
    return {"num_steps": steps, "best_peer": best,
            "best_J": None if best is None else good[best]["J"],
            "peers": {k: {"J": v["J"], "durations": v.get("durations"), "status": v["status"],
                          "iterations": v["iterations"]} for k, v in res.items()}}


if __name__ == "__main__":
    main()
