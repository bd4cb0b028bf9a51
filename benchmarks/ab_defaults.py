"""Before/after of a whole lockstep run (``run_experiment``, 20 s, slow_varying, free), in
fresh child processes, alternating, 8 rounds of 5 runs (median of each): an earlier tree
against this one with its defaults and with the earlier defaults.

    git archive <commit> teleop_net | tar -x -C /tmp/base
    .venv/bin/python benchmarks/ab_defaults.py   # edit ``variants`` for the trees
"""
import json, subprocess, sys, statistics, os
SNIP = r'''
import time, json, sys
from teleop_net import sim
ctrl = sys.argv[1]
exp = sim.make_experiment(ctrl, "slow_varying", "free", 20.0, 0)
sim.run_experiment(exp)
ts = []
for _ in range(5):
    t0 = time.perf_counter(); sim.run_experiment(exp); ts.append(time.perf_counter() - t0)
print(json.dumps(sorted(ts)[2]))
'''
variants = [("before (d945c44) proposed", os.environ.get("AB_BASE", "/tmp/base"), "proposed"),
            ("now, proposed (sampled PPC, gravity on)", os.environ.get("AB_TREE", os.getcwd()), "proposed"),
            ("now, proposed,grav_comp=0,ppc=slope_limited", os.environ.get("AB_TREE", os.getcwd()), "proposed,grav_comp=0,ppc=slope_limited")]
res = {v[0]: [] for v in variants}
for r in range(8):
    for name, tree, ctrl in variants:
        env = dict(os.environ, PYTHONPATH=tree)
        out = subprocess.run([sys.executable, "-c", SNIP, ctrl], env=env, capture_output=True, text=True, cwd="/tmp")
        if out.returncode: print(out.stderr[-500:]); continue
        res[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
for k, v in res.items():
    print(f"{k}: median {statistics.median(v)*1e3:.1f} ms per 20 s run_experiment ({[round(x*1e3,1) for x in v]})")
