"""The paper's radius protocol as one sweep, on two source trees in alternation (an A/B on one machine's hour).

    python benchmarks/radius_sweep_ab.py TREE_A TREE_B [--rounds 2] [--steps 10000] [--out benchmarks/radius_sweep_ab.json]

The sweep: the mechanism grid's fixed-latitude radius sweep (sphere_md/studies/plan.py: R = 5, 10, 20, 40, N =
100, 6 replicas, the band +-45 deg, dt = 2e-3, records every 125 steps with the trajectory, the correct model),
``--steps`` steps from placement (the fall and the pile forming), float32, in a fresh process per run with its own
empty compilation cache (``sphere_md.sweep``, the code path of ``sphere-md sweep``).  Each round runs it once with
``PYTHONPATH=TREE_A`` and once with ``TREE_B``, A first in odd rounds.  Reported per run: the stepping time (wall
minus compilation, jax.monitoring's events) and particle-steps / s.  Printed and written as json; never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from common import child_env, commit_of, write_json  # noqa: E402


def child(steps: int) -> dict:
    """One run of the sweep in this (fresh) process."""
    import numpy as np

    from sphere_md import sweep
    from sphere_md.compile_cache import compile_time
    from sphere_md.studies import plan, runner, specs

    grid = plan.GRIDS["mechanism-long"]
    part = next(s for s in specs.studies(grid) if s.name == "radius_latitude").parts[0]
    started = time.perf_counter()
    with compile_time() as compiled:
        ds = sweep(runner._params(part), list(part.radii), list(part.ns), replicas=part.replicas, seed=part.seed,
                   steps=steps, dt=part.dt, record_every=part.record_every, speed=part.speed,
                   zero_momentum=part.zero_momentum, band_width=part.band_width, trajectory=part.trajectory,
                   integrator=part.integrator, dtype=np.float32, chunk_steps=50000)
    wall = time.perf_counter() - started
    stepping = wall - compiled.seconds
    members = len(part.radii) * len(part.ns) * part.replicas
    return dict(status=str(ds.attrs["status"]), members=members, n=max(part.ns), steps=steps,
                radii=list(part.radii), wall_s=round(wall, 2), compile_s=round(compiled.seconds, 2),
                stepping_s=round(stepping, 2), particle_steps_per_s=members * max(part.ns) * steps / stepping)


def one(tree: str, steps: int, cache: str) -> dict:
    env = child_env(tree, SPHERE_MD_CACHE_DIR=cache)
    done = subprocess.run([sys.executable, __file__, "--child", "--steps", str(steps)], env=env, capture_output=True,
                          text=True, timeout=3600)
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-2000:])
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tree_a", nargs="?")
    parser.add_argument("tree_b", nargs="?")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--out", default=os.path.join(HERE, "radius_sweep_ab.json"))
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.steps)))
        return 0
    if not (args.tree_a and args.tree_b):
        parser.error("give two source trees (git worktree add /tmp/a COMMIT)")
    names = {args.tree_a: commit_of(args.tree_a), args.tree_b: commit_of(args.tree_b)}
    rounds = []
    with tempfile.TemporaryDirectory() as workdir:
        for k in range(args.rounds):
            order = (args.tree_a, args.tree_b) if k % 2 == 0 else (args.tree_b, args.tree_a)
            row = {"round": k + 1}
            for tree in order:
                row[names[tree]] = one(tree, args.steps, os.path.join(workdir, f"cache_{k}_{names[tree]}"))
            rounds.append(row)
            print(json.dumps(row), flush=True)
    medians = {name: {kind: statistics.median(r[name][kind] for r in rounds)
                      for kind in ("stepping_s", "compile_s", "particle_steps_per_s")} for name in names.values()}
    result = dict(command=f"python benchmarks/radius_sweep_ab.py {args.tree_a} {args.tree_b} --rounds {args.rounds} "
                          f"--steps {args.steps}", trees=list(names.values()), cores=os.cpu_count(),
                  date=time.strftime("%Y-%m-%d"), rounds=rounds, medians=medians)
    print(json.dumps(medians))
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
