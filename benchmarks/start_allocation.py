"""The run loop's list allocation at a default run's start, counted or not, each in a fresh process (warm cache).

    python benchmarks/start_allocation.py [--pairs 3]

Alternates ``neighbors.allocate(..., minimum=run_capacities, count=True|False)`` for the default run's start
(N = 100, R = 10), one process per call, and prints the seconds of each (tracing, lowering and loading the
programs included: what a `sphere-md run` pays).  Not a test.
"""

from __future__ import annotations

import argparse
import subprocess
import sys

CHILD = r"""
import sys, time
import sphere_md as sm
from sphere_md import capacities as cap, neighbors as nl
params = sm.Params(radius=10.0)
state = sm.random_state(params, 100, seed=0)
pos, _ = params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)
bounds = cap.run_capacities(params, state, 0.3)
start = time.perf_counter()
nbrs = nl.allocate(pos, state.active, state.diameter, params, skin=0.3, minimum=bounds, count=sys.argv[1] == "1")
nbrs.pair_i.block_until_ready()
print(time.perf_counter() - start)
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3, help="alternating (counted, not counted) pairs of processes")
    args = ap.parse_args(argv)
    times = {"counted": [], "not counted": []}
    for _ in range(args.pairs):
        for flag, name in (("1", "counted"), ("0", "not counted")):
            out = subprocess.run([sys.executable, "-c", CHILD, flag], capture_output=True, text=True, check=True)
            times[name].append(float(out.stdout.strip().splitlines()[-1]))
    for name, values in times.items():
        print(f"{name:12s} " + " ".join(f"{v:.3f}" for v in values) + " s")


if __name__ == "__main__":
    main()
