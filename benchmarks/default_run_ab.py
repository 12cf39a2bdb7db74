"""The default `sphere-md run`, cold and warm, on two source trees in alternation (an A/B on one machine's hour).

    python benchmarks/default_run_ab.py TREE_A TREE_B [--rounds 3] [--out benchmarks/default_run_ab.json]

Each round runs benchmarks/default_run.py (this file's copy, so both trees are timed the same way: a new cache
folder, the byte code written first) once with ``PYTHONPATH=TREE_A`` and once with ``PYTHONPATH=TREE_B``, A first in
odd rounds and B first in even ones.  TREE is a checkout of sphere_md (``git worktree add /tmp/a COMMIT``).
Printed and written as json; never asserted.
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
from common import write_json  # noqa: E402


def commit_of(tree: str) -> str:
    done = subprocess.run(["git", "-C", tree, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or os.path.basename(tree)


def one(tree: str, workdir: str, tag: str) -> dict:
    out = os.path.join(workdir, f"{tag}.json")
    env = dict(os.environ, PYTHONPATH=tree)
    subprocess.run([sys.executable, os.path.join(HERE, "default_run.py"), "--no-lammps", "--rounds", "1", "--out", out],
                   env=env, check=True, capture_output=True, text=True, timeout=1800)
    with open(out) as handle:
        run = json.load(handle)
    return dict(cold_s=round(run["cold"]["wall_s"], 2), warm_s=round(run["warm"]["wall_s"], 2),
                xla_compilations=run["cold"]["xla_compilations"],
                run_loop_compilations=run["cold"]["run_loop_compilations"])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tree_a")
    parser.add_argument("tree_b")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default=os.path.join(HERE, "default_run_ab.json"))
    args = parser.parse_args(argv)
    names = {args.tree_a: commit_of(args.tree_a), args.tree_b: commit_of(args.tree_b)}
    rounds = []
    with tempfile.TemporaryDirectory() as workdir:
        for k in range(args.rounds):
            order = (args.tree_a, args.tree_b) if k % 2 == 0 else (args.tree_b, args.tree_a)
            row = {"round": k + 1}
            for tree in order:
                row[names[tree]] = one(tree, workdir, f"{k}_{names[tree]}")
            rounds.append(row)
            print(json.dumps(row), flush=True)
    medians = {name: {kind: statistics.median(r[name][kind] for r in rounds) for kind in ("cold_s", "warm_s")}
               for name in names.values()}
    result = dict(command=f"python benchmarks/default_run_ab.py {args.tree_a} {args.tree_b} --rounds {args.rounds}",
                  trees=list(names.values()), cores=os.cpu_count(), date=time.strftime("%Y-%m-%d"), rounds=rounds,
                  medians=medians)
    print(json.dumps(medians))
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
