"""A/B of the step's cost between two checkouts of sphere_md (issue 20: the redesign must not slow the step).

    python benchmarks/redesign_ab.py --old DIR --new DIR [--n 16000] [--rounds 8] [--steps 400] [--out FILE]
    python benchmarks/redesign_ab.py --old DIR --new DIR --workload falling [--n 4000] [--rounds 8] [--out FILE]

Both trees are imported in child processes (two versions of one package cannot share a process), alternating
old, new, old, new, ... for ``--rounds`` rounds, so that both see the same minutes of a shared machine's load.  Each
child builds the throughput benchmark's system with its own tree (benchmarks/throughput.py: N disks on the
band, area fraction 0.6, float32, the neighbor list, guards on), runs one warm-up chunk (compilation; the
persistent cache is shared), then times ``--repeats`` chunks of ``--steps`` steps of the package's own run loop and
reports the median ms per step.  ``--workload falling``: the falling pile of benchmarks/falling_pile.py instead
(this harness's copy of it, run against each tree's sphere_md through the public ``simulate``: N disks at number
density 0.5 on the band +-45 deg, gravity on, 8 500 steps, the 8 000 after the first chunk timed).  Printed: each
round's pair, the median of the per-round ratios new / old and their spread (min, max).  ``--lockstep CHUNKS``:
both children stay alive and time one chunk each in turn (ABBA), CHUNKS pairs, so that a shared machine's drifting
load hits both alike; printed with a 95 % interval of the median ratio (binomial order statistics).  Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from scipy import stats as scipy_stats

CHILD = r"""
import json, os, statistics, sys, time
sys.path.insert(0, os.path.join(sys.argv[1], "benchmarks"))
import jax
import sphere_md
assert os.path.realpath(sphere_md.__file__).startswith(os.path.realpath(sys.argv[1]) + os.sep), sphere_md.__file__
import throughput as tp
n, steps, repeats = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
params, state = tp.sphere_system(n, 0.6, "float32")
carry, run, _ = tp.sphere_program(params, state, "neighbor", steps)
carry = jax.block_until_ready(run(carry))
times = []
for _ in range(repeats):
    start = time.perf_counter()
    carry = jax.block_until_ready(run(carry))
    times.append(time.perf_counter() - start)
print(json.dumps(dict(ms_per_step=1e3 * statistics.median(times) / steps, times=times)))
"""


FALLING_CHILD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import falling_pile
print(json.dumps(falling_pile.bench_sphere_md(int(sys.argv[2]), False)))
"""
HERE = os.path.dirname(os.path.abspath(__file__))


# --lockstep: both trees' children stay alive; each times one chunk when told to ("go" on stdin), so old and new
# alternate chunk by chunk within the same seconds (a shared host's load drifts on a scale of seconds to minutes).
LOCKSTEP_CHILD = r"""
import json, os, sys, time
sys.path.insert(0, os.path.join(sys.argv[1], "benchmarks"))
import jax
import sphere_md
# the tree asked for, not the caller's (sys.path)
assert os.path.realpath(sphere_md.__file__).startswith(os.path.realpath(sys.argv[1]) + os.sep), sphere_md.__file__
import throughput as tp
n, steps, workload = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
if workload == "falling":   # benchmarks/falling_pile.py's system: number density 0.5 on the band +-45 deg, speed 1
    import math
    import jax.numpy as jnp
    from sphere_md.initial import random_state
    from sphere_md.params import Params
    radius = math.sqrt(n / (0.5 * 4 * math.pi * math.sin(math.radians(45.0))))
    params = Params(radius=radius, latitude=math.radians(45.0))
    state = random_state(params, n, seed=0, speed=1.0, dtype=jnp.float32)
    params = params.astype(jnp.float32)
else:
    params, state = tp.sphere_system(n, 0.6, "float32")
carry, run, _ = tp.sphere_program(params, state, "neighbor", steps)
carry = jax.block_until_ready(run(carry))
print("ready", flush=True)
for line in sys.stdin:
    start = time.perf_counter()
    carry = jax.block_until_ready(run(carry))
    print(json.dumps(1e3 * (time.perf_counter() - start) / steps), flush=True)
"""


def alternate(procs: dict, chunks: int | None = None) -> dict:
    """The lockstep protocol: two children, each timing one chunk when told ("go" on stdin) and answering its
    ms/step, told in turn ABBA for ``chunks`` pairs, or (None) until a child answers something else (its run
    ended: that line is printed).  {label: [ms/step per chunk]}, both lists as long as the shorter."""
    first, second = procs
    times = {first: [], second: []}
    k = 0
    while chunks is None or k < chunks:
        for label in ((first, second) if k % 2 == 0 else (second, first)):
            procs[label].stdin.write("go\n")
            procs[label].stdin.flush()
            line = procs[label].stdout.readline().strip()
            try:
                times[label].append(float(line))
            except ValueError:
                print(label, line)
                size = min(len(v) for v in times.values())
                return {name: v[:size] for name, v in times.items()}
        k += 1
    return times


def lockstep(old_tree: str, new_tree: str, n: int, steps: int, chunks: int, workload: str = "settled") -> dict:
    """Per-chunk ms/step of both trees, alternating old, new, new, old, ... (ABBA) for ``chunks`` pairs."""
    procs = {}
    for label, tree in (("old", old_tree), ("new", new_tree)):
        env = dict(os.environ, PYTHONPATH=tree, JAX_PLATFORMS="cpu")
        # cwd=tree: "python -c" puts the working folder first on sys.path, which would otherwise import the
        # caller's tree for both labels (it did, until session 16, when this was run from a checkout's root)
        procs[label] = subprocess.Popen([sys.executable, "-c", LOCKSTEP_CHILD, tree, str(n), str(steps), workload],
                                        env=env, cwd=tree,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    for proc in procs.values():
        assert proc.stdout.readline().strip() == "ready"
    try:
        times = alternate(procs, chunks)
    finally:
        for proc in procs.values():
            proc.stdin.close()
            proc.wait(timeout=60)
    ratios = [b / a for a, b in zip(times["old"], times["new"], strict=True)]
    return dict(workload=f"{workload}-lockstep", n=n, steps=steps, chunks=chunks, old_ms=times["old"],
                new_ms=times["new"], ratios=ratios, median_ratio=statistics.median(ratios), min_ratio=min(ratios),
                max_ratio=max(ratios), old_median_ms=statistics.median(times["old"]),
                new_median_ms=statistics.median(times["new"]))


def child(tree: str, n: int, steps: int, repeats: int, workload: str = "settled") -> dict:
    env = dict(os.environ, PYTHONPATH=tree, JAX_PLATFORMS="cpu")
    argv = ([sys.executable, "-c", CHILD, tree, str(n), str(steps), str(repeats)] if workload == "settled" else
            [sys.executable, "-c", FALLING_CHILD, HERE, str(n)])
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=1800, cwd=tree)
    if done.returncode != 0:
        raise SystemExit(f"the child for {tree} failed: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", required=True)
    parser.add_argument("--new", required=True)
    parser.add_argument("--n", type=int, default=16000)
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workload", choices=("settled", "falling"), default="settled")
    parser.add_argument("--lockstep", type=int, default=0, metavar="CHUNKS",
                        help="keep both children alive and alternate CHUNKS pairs of chunks (the falling pile: both "
                             "trees step the same states, their float results being equal)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.lockstep:
        summary = lockstep(args.old, args.new, args.n, args.steps, args.lockstep, args.workload)
        # the median of the per-pair ratios and a 95 % interval of it (order statistics of the binomial)
        ranked = sorted(summary["ratios"])
        k = len(ranked)
        low, high = scipy_stats.binom.interval(0.95, k, 0.5)
        summary["median_ratio_ci95"] = [ranked[max(int(low) - 1, 0)], ranked[min(int(high), k - 1)]]
        print(f"{args.workload} lockstep, {k} chunk pairs of {args.steps} steps: "
              f"old median {summary['old_median_ms']:.3f} ms/step, "
              f"new median {summary['new_median_ms']:.3f}; new / old median {summary['median_ratio']:.3f} "
              f"(95 % CI {summary['median_ratio_ci95'][0]:.3f} - {summary['median_ratio_ci95'][1]:.3f}; "
              f"min {summary['min_ratio']:.3f}, max {summary['max_ratio']:.3f})")
        if args.out:
            with open(args.out, "w") as handle:
                json.dump(summary, handle, indent=1)
        return 0
    rounds = []
    started = time.perf_counter()
    for k in range(args.rounds):
        old = child(args.old, args.n, args.steps, args.repeats, args.workload)
        new = child(args.new, args.n, args.steps, args.repeats, args.workload)
        rounds.append(dict(old_ms=old["ms_per_step"], new_ms=new["ms_per_step"],
                           ratio=new["ms_per_step"] / old["ms_per_step"]))
        print(f"round {k + 1}: old {old['ms_per_step']:.3f} ms/step, new {new['ms_per_step']:.3f} ms/step, "
              f"new / old {rounds[-1]['ratio']:.3f}", flush=True)
    ratios = [r["ratio"] for r in rounds]
    summary = dict(workload=args.workload, n=args.n, steps=args.steps, rounds=rounds, median_ratio=statistics.median(ratios),
                   min_ratio=min(ratios), max_ratio=max(ratios),
                   old_median_ms=statistics.median(r["old_ms"] for r in rounds),
                   new_median_ms=statistics.median(r["new_ms"] for r in rounds),
                   wall_s=time.perf_counter() - started, machine=os.uname().nodename, cores=os.cpu_count())
    print(f"new / old: median {summary['median_ratio']:.3f} (min {summary['min_ratio']:.3f}, "
          f"max {summary['max_ratio']:.3f}) over {args.rounds} rounds")
    if args.out:
        with open(args.out, "w") as handle:
            json.dump(summary, handle, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
