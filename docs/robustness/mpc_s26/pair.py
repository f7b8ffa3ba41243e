"""Paired comparison of the delayed multi-swing MPC on the plan's grid and with the coarse
look-ahead (session 26), the same robots: python pair.py [DIR]"""
import json, sys
from math import comb
from pathlib import Path
d = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
def load(la, s):
    out = []
    for first in (0, 100):
        f = d / f"look_{la}_{s}_{first}.json"
        if f.exists():
            out += json.loads(f.read_text())
    return out
for s in ("0.01", "0.02", "0.05"):
    A, L = load("none", s), load("35-40", s)
    n = min(len(A), len(L))
    A, L = A[:n], L[:n]
    assert [r["robot"] for r in A] == [r["robot"] for r in L]
    a = [r["success"] for r in A]; l = [r["success"] for r in L]
    b = sum(x and not y for x, y in zip(a, l)); c = sum(y and not x for x, y in zip(a, l))
    k = min(b, c)
    p = min(1.0, 2 * sum(comb(b + c, i) for i in range(k + 1)) / 2 ** (b + c)) if b + c else 1.0
    miss = lambda R: [sum(1 for r in R if not r["success"] and len(r["errors_mm"]) == j + 1) for j in range(3)]
    print(f"+-{float(s)*100:g} %, robots {A[0]['robot']}-{A[-1]['robot']}: plan's grid {sum(a)}/{n}, "
          f"look-ahead {sum(l)}/{n}; only plan's grid {b}, only look-ahead {c}, exact McNemar p {p:.2f}; "
          f"missed bar 1/2/3: {miss(A)} against {miss(L)}")
