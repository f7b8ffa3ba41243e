"""Session 14: the table of the runs explore.py wrote (EXPLORE_OUT JSON files).

    python summary.py [--figure OUT.png] FILE.json ...

Per file: controller, mismatch, robots, all three bars caught (with a 95 % Wilson
interval), how many runs stopped at bar 1, 2 and 3, and the re-plans' CPU times; files of
one controller and level (e.g. robots 0-99 and 100-199) also together, as one row and one
point of the figure.
"""
import json
import sys

import numpy as np


def wilson(k, n, z=1.96):
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


print("| controller | mismatch | robots | all three bars | 95 % interval | missed bar 1 / 2 / 3 "
      "| nominal robot | re-plans CPU median / p95 [ms] |")
print("|---|---|---|---|---|---|---|---|")
args = sys.argv[1:]
figure = None
if args and args[0] == "--figure":
    figure, args = args[1], args[2:]
groups = {}   # (controller, spread) -> [caught, robots, misses per bar, files]
for f in args:
    r = json.load(open(f))
    runs = [x for x in r["runs"] if x["robot"] >= 0]
    nominal = [x for x in r["runs"] if x["robot"] < 0]
    k, n = sum(x["success"] for x in runs), len(runs)
    lo, hi = wilson(k, n)
    miss = [sum(1 for x in runs if not x["success"] and x["grasped"] == b) for b in range(3)]
    name = ("law" if r["config"] == "law" else
            f"adaptive MPC{', delayed' if r['delayed'] else ''} ({r['config']})")
    q = r["replan_ms"]
    t = f"{q['cpu_median']:.0f} / {q['cpu_p95']:.0f}" if q["count"] else "-"
    nom = ("all three" if nominal and nominal[0]["success"] else
           f"{nominal[0]['grasped']} bars" if nominal else "-")
    g = groups.setdefault((name, r["spread"]), [0, 0, [0, 0, 0], 0])
    g[0], g[1], g[3] = g[0] + k, g[1] + n, g[3] + 1
    g[2] = [a + b for a, b in zip(g[2], miss)]
    print(f"| {name} | +-{100 * r['spread']:g} % | {r['first']}-{r['first'] + n - 1} | "
          f"{k} of {n} ({100 * k / n:.0f} %) | {100 * lo:.0f}-{100 * hi:.0f} % | "
          f"{' / '.join(map(str, miss))} | {nom} | {t} |")

curves = {}
for (name, spread), (k, n, miss, files) in sorted(groups.items()):
    curves.setdefault(name, []).append((spread, k, n))
    if files > 1:       # the files of one controller and level together
        lo, hi = wilson(k, n)
        print(f"| {name}, together | +-{100 * spread:g} % | {n} robots ({files} runs) | "
              f"{k} of {n} ({100 * k / n:.1f} %) | {100 * lo:.0f}-{100 * hi:.0f} % | "
              f"{' / '.join(map(str, miss))} | - | - |")

if figure:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.8))
    for i, (name, pts) in enumerate(sorted(curves.items())):
        pts.sort()
        x = np.array([100 * p[0] for p in pts]) * (1 + 0.03 * (i - 1))
        y = np.array([100 * p[1] / p[2] for p in pts])
        ci = np.array([wilson(p[1], p[2]) for p in pts]) * 100
        ax.errorbar(x, y, yerr=[y - ci[:, 0], ci[:, 1] - y], marker="o", capsize=3,
                    label=f"{name} ({' / '.join(str(p[2]) for p in pts)} robots)")
    targets = {1: 95, 2: 90, 5: 70}
    ax.plot(list(targets), list(targets.values()), "k_", ms=18, mew=2,
            label="issue 16 target (delayed MPC)")
    ax.set_xscale("log")
    ax.set_xticks([1, 2, 5], ["+-1 %", "+-2 %", "+-5 %"])
    ax.minorticks_off()
    ax.set_xlabel("parameter mismatch (nine parameters, uniform)")
    ax.set_ylabel("all three bars caught within 1 cm [%]")
    ax.set_ylim(0, 102)
    ax.set_title("multi-swing, event-based runs (95 % Wilson intervals)", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2)
    fig.tight_layout()
    fig.savefig(figure, dpi=120)
