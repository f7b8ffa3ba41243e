import sys
exec(open("explore.py").read().split("res = []")[0])
b = int(sys.argv[5]) if len(sys.argv) > 5 else 0
c.reset()
r = R.multiswing_event_run(mp, sol, c.policy, R._pick(pb, b))
print(name, "robot", b, r["grasped"], [round(1e3*e, 1) for e in r["errors_m"]])
for rp in c.replans:
    print(f"  ph {rp.phase} t {rp.t_in_phase:.3f} {'P' if rp.periodic else 'E'} J {rp.cost:.3f} warm {rp.warm_cost:.3f} {rp.status.name} cpu {1e3*rp.cpu_s:.0f}")
