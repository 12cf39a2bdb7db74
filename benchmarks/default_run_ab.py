"""The default `sphere-md run`, cold and warm, on two source trees in alternation (an A/B on one machine's hour).

    python benchmarks/default_run_ab.py TREE_A TREE_B [--rounds 3] [--out benchmarks/default_run_ab.json]
        [--site-a DIR] [--site-b DIR]

Each round runs benchmarks/default_run.py (this file's copy, so both trees are timed the same way: a new cache
folder, the byte code written first) once with ``PYTHONPATH=TREE_A`` and once with ``PYTHONPATH=TREE_B``, A first in
odd rounds and B first in even ones.  TREE is a checkout of sphere_md (``git worktree add /tmp/a COMMIT``).
``--site-a`` / ``--site-b``: a folder of packages (``pip install --target DIR PACKAGE==VERSION``) put on PYTHONPATH
after that side's tree, ahead of the environment's own: an A/B of one dependency's version (the two sides may then
name the same tree).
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
from common import commit_of, write_json  # noqa: E402


def one(tree: str, workdir: str, tag: str, site: str | None = None) -> dict:
    out = os.path.join(workdir, f"{tag}.json")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree] + ([site] if site else [])))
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
    parser.add_argument("--site-a", default=None, help="packages on PYTHONPATH after TREE_A (pip install --target)")
    parser.add_argument("--site-b", default=None, help="packages on PYTHONPATH after TREE_B")
    args = parser.parse_args(argv)
    sides = [(args.tree_a, args.site_a), (args.tree_b, args.site_b)]
    names = {side: commit_of(side[0]) + (f"+{os.path.basename(os.path.normpath(side[1]))}" if side[1] else "")
             for side in sides}
    if len(set(names.values())) < 2:
        parser.error("the two sides are the same tree and site: give another tree, --site-a or --site-b")
    rounds = []
    with tempfile.TemporaryDirectory() as workdir:
        for k in range(args.rounds):
            order = sides if k % 2 == 0 else sides[::-1]
            row = {"round": k + 1}
            for side in order:
                row[names[side]] = one(side[0], workdir, f"{k}_{names[side]}".replace("+", "_"), side[1])
            rounds.append(row)
            print(json.dumps(row), flush=True)
    medians = {name: {kind: statistics.median(r[name][kind] for r in rounds) for kind in ("cold_s", "warm_s")}
               for name in names.values()}
    sites = "".join(f" --site-{s} {d}" for s, d in (("a", args.site_a), ("b", args.site_b)) if d)
    result = dict(command=f"python benchmarks/default_run_ab.py {args.tree_a} {args.tree_b} --rounds {args.rounds}"
                          + sites,
                  trees=list(names.values()), cores=os.cpu_count(), date=time.strftime("%Y-%m-%d"), rounds=rounds,
                  medians=medians)
    print(json.dumps(medians))
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
