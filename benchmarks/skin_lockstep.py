"""Lockstep A/B of the neighbor list's skin and contact fraction, through `sphere_md.simulate`, ABBA per chunk.

    python benchmarks/skin_lockstep.py SKIN_A,FRACTION_A SKIN_B,FRACTION_B N CHUNK [--out FILE.json]
    WORKLOAD=settled STEPS=5000 python benchmarks/skin_lockstep.py 0.3,0.0833333 0.5,0.25 16000 250

Two child processes run the same system (the falling pile of benchmarks/falling_pile.py, or with WORKLOAD=settled
the settled packing of benchmarks/throughput.py) with the two (skin, sphere_md.neighbors.CONTACT_FRACTION) pairs;
each waits in `simulate`'s chunk callback until told to go, so the two alternate chunk by chunk (ABBA) and a
shared machine's drifting load hits both alike.  Printed: both per-chunk ms/step series, their means and the
median of the per-chunk ratios b / a.  Behind DEFAULT_SKIN and CONTACT_FRACTION (docs/results/performance.md,
session 18).  Not a test.
"""
import argparse
import json
import os
import platform
import statistics
import subprocess
import sys

from redesign_ab import alternate  # benchmarks/, the script's own folder

HERE = os.path.dirname(os.path.abspath(__file__))
CHILD = r'''
import sys, time, math, os
os.environ.setdefault("SPHERE_MD_CACHE_DIR", "off")
skin = float(sys.argv[1]); cf = float(sys.argv[2]); n = int(sys.argv[3]); chunk = int(sys.argv[4])
import jax
import sphere_md.neighbors as nl
import sphere_md.neighbors.verlet_list as vl
nl.CONTACT_FRACTION = cf; vl.CONTACT_FRACTION = cf
vl.CONTACT_BUILD_FRACTION = 0.5 * (1 - cf); nl.CONTACT_BUILD_FRACTION = 0.5 * (1 - cf)
from sphere_md import simulate
from sphere_md.initial import random_state
from sphere_md.params import Params
if os.environ.get("WORKLOAD") == "settled":
    sys.path.insert(0, os.environ["BENCHMARKS_DIR"])
    import throughput as tp
    p, st = tp.sphere_system(n, 0.6, "float32")
else:
    R = math.sqrt(n / (0.5 * 4 * math.pi * math.sin(math.radians(45))))
    p = Params(radius=R, latitude=math.radians(45))
    st = random_state(p, n, seed=0, speed=1.0, dtype=jax.numpy.float32)
steps = int(os.environ.get("STEPS", 8500))
last = [None]
def cb(_):
    now = time.perf_counter()
    print("ready" if last[0] is None else 1e3 * (now - last[0]) / chunk, flush=True)
    sys.stdin.readline()
    last[0] = time.perf_counter()
res = simulate(p, st, steps=steps, dt=1e-3, record_every=chunk, chunk_steps=chunk, pairs="neighbor", skin=skin, callback=cb)
print("builds", res.neighbor_stats, flush=True)
'''
def _start(variant: str, n: int, chunk: int) -> subprocess.Popen:
    skin, fraction = variant.split(",")
    env = dict(os.environ, JAX_PLATFORMS="cpu", BENCHMARKS_DIR=HERE, PYTHONPATH=os.path.dirname(HERE))
    return subprocess.Popen([sys.executable, "-c", CHILD, skin, fraction, str(n), str(chunk)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=env)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="SKIN,CONTACT_FRACTION of the first child")
    parser.add_argument("b", help="SKIN,CONTACT_FRACTION of the second")
    parser.add_argument("n", type=int)
    parser.add_argument("chunk", type=int)
    parser.add_argument("--out", help="a json file the result is appended to (one row per comparison)")
    args = parser.parse_args(argv)
    a, b, n, chunk = args.a, args.b, args.n, args.chunk
    procs = {"a": _start(a, n, chunk), "b": _start(b, n, chunk)}
    for proc in procs.values():       # each child's first chunk (compilation) is not timed
        assert proc.stdout.readline().strip() == "ready"
    times = alternate(procs)            # until the runs end; redesign_ab.py's ABBA protocol
    m = len(times["a"])
    ratios = [y / x for x, y in zip(times["a"], times["b"], strict=True)]
    row = dict(a=a, b=b, n=n, chunk=chunk, workload=os.environ.get("WORKLOAD", "falling"),
               steps=int(os.environ.get("STEPS", 8500)), machine=platform.processor() or platform.machine(),
               a_mean=sum(times["a"]) / m, b_mean=sum(times["b"]) / m, median_ratio=statistics.median(ratios),
               a_ms=[round(x, 4) for x in times["a"]], b_ms=[round(x, 4) for x in times["b"]])
    print(json.dumps(row))
    if args.out:
        rows = json.load(open(args.out)) if os.path.exists(args.out) else []
        with open(args.out + ".tmp", "w") as handle:
            json.dump(rows + [row], handle, indent=1)
        os.replace(args.out + ".tmp", args.out)
    for proc in procs.values():
        try:
            proc.stdin.write("go\n" * 3)
            proc.stdin.close()
        except BrokenPipeError:
            pass
        proc.wait(timeout=60)


if __name__ == "__main__":
    main()
