"""Sessions 27 and 29: the +-1 % variants of diag.py on robots 0-99, paired with one of them.

    python pair.py               # session 27's runs here, against ``nolimit``; pair.txt
    python pair.py DIR BASE      # every diag_VARIANT_0.01_*.json in DIR against BASE;
                                 # DIR/pair.txt (session 29: ../mpc_s29 delayed)
    python pair.py DIR BASE 0.02 # the same at another spread: DIR/pair_0.02.txt (session 30)
    python pair.py DIR BASE 0.01 BASE_DIR   # BASE's runs read from BASE_DIR (session 30:
                                 # mpc_s30/before against ../mpc_s29 delayed)

The default also pairs with sessions 19-20's study rows (``results.json``)."""
import json
import re
import sys
from math import comb
from pathlib import Path
here = Path(__file__).resolve().parent


def load(*names, folder=here):
    out = {}
    for n in names:
        f = folder / n
        if f.exists():
            out.update({r["robot"]: r for r in json.loads(f.read_text())})
    return out


def mcnemar(b, c):
    k = min(b, c)
    return min(1.0, 2 * sum(comb(b + c, i) for i in range(k + 1)) / 2 ** (b + c)) if b + c else 1.0


def variants(folder, spread="0.01"):
    """Every variant with diag_VARIANT_SPREAD_*.json in ``folder``, its halves merged."""
    tag = re.escape(spread)
    names = sorted({re.match(rf"diag_(.+)_{tag}_", f.name).group(1)
                    for f in folder.glob(f"diag_*_{spread}_*.json")})
    return {n: load(*(f.name for f in sorted(folder.glob(f"diag_{n}_{spread}_*.json"))),
                    folder=folder) for n in names}


study = json.loads((here.parent / "results.json").read_text())["multiswing"]
i = study["mismatch"].index(0.01)
V = {"nolimit": load("diag_nolimit_0.01_0-100.json"),
     "nolimit_nolead12": load("diag_nolimit_nolead12_0.01_0-66.json", "diag_nolimit_nolead12_0.01_66-34.json"),
     "delayed_nolead12": load("diag_delayed_nolead12_0.01_0-31.json"),
     "undelayed MPC, sessions 19-20": dict(enumerate(study["event_runs"]["mpc"][i])),
     "delayed MPC, sessions 19-20": dict(enumerate(study["event_runs"]["mpc_delayed"][i]))}
base_name, spread = "nolimit", "0.01"
if len(sys.argv) > 1:
    out_dir, base_name = Path(sys.argv[1]).resolve(), sys.argv[2]
    spread = sys.argv[3] if len(sys.argv) > 3 else spread
    V = variants(out_dir, spread)
    if len(sys.argv) > 4:
        V = {base_name: variants(Path(sys.argv[4]).resolve(), spread)[base_name], **V}
else:
    out_dir = here
base = V[base_name]
lines = []
for name, R in V.items():
    rb = sorted(k for k in set(base) & set(R) if k < 100)
    if not rb:
        continue
    b = sum(base[k]["success"] and not R[k]["success"] for k in rb)
    c = sum(R[k]["success"] and not base[k]["success"] for k in rb)
    miss = [sum(1 for k in rb if not R[k]["success"] and len(R[k]["errors_mm"]) == j + 1) for j in range(3)]
    lines.append(f"{name}: robots {rb[0]}-{rb[-1]} ({len(rb)}), all three bars {sum(R[k]['success'] for k in rb)} "
                 f"({base_name} {sum(base[k]['success'] for k in rb)}); caught by {base_name} only {b}, by this only {c}, "
                 f"exact McNemar p {mcnemar(b, c):.3f}; missed bar 1/2/3 {miss}")
print("\n".join(lines))
(out_dir / ("pair.txt" if spread == "0.01" else f"pair_{spread}.txt")).write_text(
    "\n".join(lines) + "\n")
