"""`make reproduce` end to end: the quick grid in a fresh process with an empty compilation cache, per --jobs.

    python benchmarks/quick_grid.py [--jobs 2,1] [--out benchmarks/quick_grid.json]

Issue 21, item 5 (b).  For each worker count (``sphere-md reproduce --quick --jobs J``, alternated in the order
given): a new output folder and a new cache folder, the byte code already written (as by a user's first command;
this VM's PYTHONDONTWRITEBYTECODE=1 is removed as the Makefile removes it), the process's whole wall time, and from
its log the reproduction's own total, the pool's busy time per worker, and the studies' summed compile and
stepping time (each part measured in the process that ran it; with two workers both share the two cores, so these
sums exceed the wall time).  Printed and written as json; never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from common import child_env, write_json  # noqa: E402

REPO = os.path.dirname(HERE)


def one(jobs: int, workdir: str, tag: str) -> dict:
    out, cache = os.path.join(workdir, f"out_{tag}"), os.path.join(workdir, f"cache_{tag}")
    command = [sys.executable, "-m", "sphere_md", "reproduce", "--quick", "--out", out, "--jobs", str(jobs)]
    start = time.perf_counter()
    done = subprocess.run(command, env=child_env(REPO, SPHERE_MD_CACHE_DIR=cache), capture_output=True, text=True,
                          timeout=3600)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"reproduce --jobs {jobs} failed: {done.stderr[-2000:]}")
    log = done.stdout
    total = re.search(r"done in (\d+) s", log)
    parts = re.search(r"\(workers and child processes included\): (\d+) s compiling (\d+) programs, (\d+) s stepping",
                      log)
    busy = re.search(r"workers busy ([\d, ]+) s of (\d+) s", log)
    return dict(jobs=jobs, process_wall_s=round(wall, 1), reproduce_s=int(total.group(1)) if total else None,
                parts_compile_s=int(parts.group(1)) if parts else None,
                parts_programs=int(parts.group(2)) if parts else None,
                parts_stepping_s=int(parts.group(3)) if parts else None,
                workers_busy_s=[int(b) for b in busy.group(1).split(",")] if busy else None,
                pool_span_s=int(busy.group(2)) if busy else None)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", default="2,1", help="comma-separated worker counts, run in this order")
    parser.add_argument("--out", default=os.path.join(HERE, "quick_grid.json"))
    args = parser.parse_args(argv)
    subprocess.run([sys.executable, "-c", "import sphere_md.studies.reproduce, sphere_md.studies.report"],
                   env=child_env(REPO), check=True)
    runs = []
    with tempfile.TemporaryDirectory() as workdir:
        for k, jobs in enumerate(int(j) for j in args.jobs.split(",")):
            runs.append(one(jobs, workdir, str(k)))
            print(json.dumps(runs[-1]), flush=True)
    result = dict(command=f"python benchmarks/quick_grid.py --jobs {args.jobs}", cores=os.cpu_count(),
                  date=time.strftime("%Y-%m-%d"), runs=runs)
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
