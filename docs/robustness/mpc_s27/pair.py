"""Sessions 27-28: the +-1 % variants of diag.py on robots 0-99, paired with the one without
a time limit (``nolimit``) and with sessions 19-20's study rows (``results.json``):
python pair.py  (in this folder; writes pair.txt)"""
import json
from math import comb
from pathlib import Path
here = Path(__file__).resolve().parent


def load(*names):
    out = {}
    for n in names:
        f = here / n
        if f.exists():
            out.update({r["robot"]: r for r in json.loads(f.read_text())})
    return out


def mcnemar(b, c):
    k = min(b, c)
    return min(1.0, 2 * sum(comb(b + c, i) for i in range(k + 1)) / 2 ** (b + c)) if b + c else 1.0


study = json.loads((here.parent / "results.json").read_text())["multiswing"]
i = study["mismatch"].index(0.01)
V = {"nolimit": load("diag_nolimit_0.01_0-100.json"),
     "nolimit_nolead12": load("diag_nolimit_nolead12_0.01_0-66.json", "diag_nolimit_nolead12_0.01_66-34.json"),
     "delayed_nolead12": load("diag_delayed_nolead12_0.01_0-31.json"),
     "pipelined": load("diag_pipelined_0.01_0-50.json", "diag_pipelined_0.01_50-50.json"),
     "nolimit_pipelined": load("diag_nolimit_pipelined_0.01_0-50.json",
                               "diag_nolimit_pipelined_0.01_50-50.json"),
     "fixed_pipelined": load("diag_fixed_pipelined_0.01_0-50.json",
                             "diag_fixed_pipelined_0.01_50-50.json"),
     "fixed_pipelined10": load("diag_fixed_pipelined10_0.01_0-50.json",
                               "diag_fixed_pipelined10_0.01_50-50.json"),
     "pipelined_cheap": load("diag_pipelined_cheap_0.01_0-50.json",
                             "diag_pipelined_cheap_0.01_50-50.json"),
     "fixed_pipelined5": load("diag_fixed_pipelined5_0.01_0-50.json",
                              "diag_fixed_pipelined5_0.01_50-50.json"),
     "undelayed MPC, sessions 19-20": dict(enumerate(study["event_runs"]["mpc"][i])),
     "delayed MPC, sessions 19-20": dict(enumerate(study["event_runs"]["mpc_delayed"][i]))}
base = V["nolimit"]
lines = []
for name, R in V.items():
    rb = sorted(k for k in set(base) & set(R) if k < 100)
    if not rb:
        continue
    b = sum(base[k]["success"] and not R[k]["success"] for k in rb)
    c = sum(R[k]["success"] and not base[k]["success"] for k in rb)
    miss = [sum(1 for k in rb if not R[k]["success"] and len(R[k]["errors_mm"]) == j + 1) for j in range(3)]
    lines.append(f"{name}: robots {rb[0]}-{rb[-1]} ({len(rb)}), all three bars {sum(R[k]['success'] for k in rb)} "
                 f"(nolimit {sum(base[k]['success'] for k in rb)}); caught by nolimit only {b}, by this only {c}, "
                 f"exact McNemar p {mcnemar(b, c):.3f}; missed bar 1/2/3 {miss}")
print("\n".join(lines))
(here / "pair.txt").write_text("\n".join(lines) + "\n")
