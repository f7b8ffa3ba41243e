import json, sys
from stiffopt import design_study as ds
out = {}
for kind in ("variable", "fixed"):
    r = ds.codesign(kind, ds.FULL["codesign_targets"], ds.FULL["max_iter"])
    out[kind] = r
    print(kind, r["kappa"], r["B"], r["F"], r["evaluations"], r["success"], r["message"], round(r["seconds"]), flush=True)
json.dump(out, open("/tmp/s36/cd_design.json", "w"), indent=1, default=str)
