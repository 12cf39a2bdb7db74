"""The default `sphere-md run` (N = 100, R = 10, 10 000 steps), cold and warm, against LAMMPS on the flat analogue.

    python benchmarks/default_run.py [--out benchmarks/default_run.json] [--no-lammps] [--rounds 3]

Issue 21, item 5 (c): what a user pays for the first and for the next run.
* cold: a new process with an empty compilation-cache folder (SPHERE_MD_CACHE_DIR), so every program compiles;
* warm: the same command again, every program loaded from that cache;
each the whole process's wall time (start-up, import, placement, compile or load, stepping, the file; the median
of ``--rounds`` cold + warm pairs, each pair with its own new folder, the byte code written beforehand as a user's
first process writes it), with the
number of XLA programs from JAX's own log (JAX_LOG_COMPILES=1: "Finished XLA compilation of <name>", logged for
a program loaded from the persistent cache too) and
those of the run loop (scan_records / advance).  LAMMPS gran/hooke runs the same 100 disks on the strip of the
band's width and length (2 pi R x 2 R L, gravity, walls; benchmarks/falling_pile.py's input, 10 000 steps after
none), on 1 and 2 MPI ranks, by its "Loop time" and by its process's wall time.  Printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import child_env  # noqa: E402
from falling_pile import _LAMMPS_INPUT, lammps_env  # noqa: E402

RADIUS, N, STEPS, LATITUDE_DEG = 10.0, 100, 10000, 45.0
RUN_LOOP = ("scan_records", "advance")


def byte_compile() -> None:
    """One untimed import of the CLI, so that the timed processes find the byte code a user's earlier one wrote."""
    with tempfile.TemporaryDirectory() as elsewhere:
        subprocess.run([sys.executable, "-c", "import sphere_md.cli; sphere_md.cli.build_parser()"], env=child_env(),
                       check=True, cwd=elsewhere)


def sphere_md_run(cache: str, workdir: str) -> dict:
    env = child_env(SPHERE_MD_CACHE_DIR=cache, JAX_LOG_COMPILES="1")
    out = os.path.join(workdir, "run.nc")
    start = time.perf_counter()
    # cwd=workdir: "python -m" puts the working folder first on sys.path, ahead of PYTHONPATH, so run from a
    # checkout it imported that checkout's sphere_md whatever tree benchmarks/default_run_ab.py named (its A/Bs of
    # two trees before session 21 timed one tree twice)
    done = subprocess.run([sys.executable, "-m", "sphere_md", "run", "--out", out, "--no-progress"], env=env,
                          capture_output=True, text=True, timeout=1800, cwd=workdir)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"sphere-md run failed: {done.stderr[-2000:]}")
    names = re.findall(r"Finished XLA compilation of (\S+)", done.stderr)
    return dict(wall_s=wall, xla_compilations=len(names),
                run_loop_compilations=sum(any(k in name for k in RUN_LOOP) for name in names))


def lammps_run(ranks: int, workdir: str) -> dict:
    found, why = lammps_env()
    if found is None:
        return dict(ranks=ranks, skipped=why)
    env, lmp, mpiexec = found
    length, width = 2 * math.pi * RADIUS, 2 * RADIUS * math.radians(LATITUDE_DEG)
    path = os.path.join(workdir, "default.in")
    with open(path, "w") as handle:
        handle.write(_LAMMPS_INPUT.format(length=length, width=width, n=N, seed=12346, warmup=0, timed=STEPS))
    start = time.perf_counter()
    done = subprocess.run([mpiexec, "-n", str(ranks), lmp, "-in", path, "-log", "none", "-nocite"], env=env,
                          capture_output=True, text=True, timeout=600, cwd=workdir)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        return dict(ranks=ranks, skipped=f"LAMMPS failed (rc {done.returncode}): {done.stderr[-400:]}")
    loops = [line for line in done.stdout.splitlines() if line.startswith("Loop time of")]
    return dict(ranks=ranks, loop_s=float(loops[-1].split()[3]), process_wall_s=wall)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "default_run.json"))
    parser.add_argument("--no-lammps", action="store_true")
    parser.add_argument("--rounds", type=int, default=3, help="cold + warm pairs, each with a new cache folder "
                                                              "(the medians are reported)")
    args = parser.parse_args(argv)
    byte_compile()
    rounds = []
    with tempfile.TemporaryDirectory() as workdir:
        for k in range(args.rounds):
            cache = os.path.join(workdir, f"cache{k}")
            rounds.append((sphere_md_run(cache, workdir), sphere_md_run(cache, workdir)))
        lammps = [] if args.no_lammps else [lammps_run(r, workdir) for r in (1, 2)]
    median = len(rounds) // 2
    cold = dict(sorted((c for c, _ in rounds), key=lambda r: r["wall_s"])[median], all_wall_s=[c["wall_s"] for c, _
                                                                                            in rounds])
    warm = dict(sorted((w for _, w in rounds), key=lambda r: r["wall_s"])[median], all_wall_s=[w["wall_s"] for _, w
                                                                                            in rounds])
    rows = [("sphere_md cold (empty cache)", cold["wall_s"], f"{cold['xla_compilations']} XLA programs, run loop "
             f"{cold['run_loop_compilations']}"),
            ("sphere_md warm (cache filled)", warm["wall_s"], f"{warm['xla_compilations']} programs, loaded from the cache")]
    for lam in lammps:
        if "skipped" not in lam:
            rows.append((f"LAMMPS {lam['ranks']} rank(s)", lam["process_wall_s"], f"loop {lam['loop_s']:.3f} s"))
    print(f"default run: N = {N}, R = {RADIUS:g}, {STEPS} steps ({os.cpu_count()} cores)")
    for name, wall, note in rows:
        print(f"  {name:32s} {wall:7.2f} s   {note}")
    result = dict(command="python benchmarks/default_run.py", machine=os.uname().nodename, cores=os.cpu_count(),
                  n=N, radius=RADIUS, steps=STEPS, cold=cold, warm=warm, lammps=lammps,
                  date=time.strftime("%Y-%m-%d"))
    with open(args.out, "w") as handle:
        json.dump(result, handle, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
