import json, sys
sys.path.insert(0, "/work/main/benchmarks")
import run
out = [run.peer_casadi(400, fixed) for fixed in (False, True)]
for e in out:
    print(e["name"], "ours %.4f peer %.4f (first %.3f) ratio %.3g J %.6g/%.6g its %s/%s %s" % (e["ours_s"], e["peer_s"], e["peer_first_s"], e["ratio"], e["ours_J"], e["peer_J"], e["ours_iterations"], e["peer_iterations"], e["peer_status"]))
json.dump(out, open("/tmp/s36/peer_swing.json", "w"), indent=1, default=str)
