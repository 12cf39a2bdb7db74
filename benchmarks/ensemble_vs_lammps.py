"""An ensemble of 16 members of 250 disks: one sphere_md sweep against LAMMPS running the same 16 members two at a time.

    python benchmarks/ensemble_vs_lammps.py [--out benchmarks/ensemble_vs_lammps.json] [--steps 20000]

The members: R = 8, 10, 12, 14 (4 replicas each), N = 250 on the band +-45 deg, placed at random (speed 1), gravity
on (the disks fall and pile on the bottom parallel), the paper's contact model, dt = 1e-3, float32.

  sphere_md  one :func:`sphere_md.sweep` of the 16 members (the code path of ``sphere-md sweep``), in a fresh
             Python process with the persistent compilation cache off: a warm-up chunk of WARMUP steps, then
             ``--steps`` steps timed from the callback after the first chunk to the return (records every 500
             steps).  Reported: the timed stepping, the compilation (jax.monitoring's events), the sweep call and
             the whole process (start-up, imports and placement included).
  LAMMPS     gran/hooke on each member's flat analogue (issue 21's input of benchmarks/falling_pile.py: box
             2 pi R x 2 R L, create_atoms random, nve/sphere, walls, gravity; ``run WARMUP`` then ``run STEPS``),
             one MPI rank each, two members at a time on the two cores; reported: the summed "Loop time" of the
             timed runs and the wall time of all 16 processes, start-up included.

Ratios (sphere_md / LAMMPS, > 1 is sphere_md faster): stepping (LAMMPS's summed loop time / 2, the two cores
busy, against sphere_md's timed stepping) and end to end (the wall of the 16 LAMMPS processes against the sphere_md
process).  Not a test: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from common import child_env, write_json  # noqa: E402
from falling_pile import _LAMMPS_INPUT, lammps_env  # noqa: E402

RADII = (8.0, 10.0, 12.0, 14.0)
REPLICAS = 4
N = 250
LATITUDE_DEG = 45.0
DT = 1e-3
WARMUP = 1000
RECORD_EVERY = 500


def child(steps: int) -> dict:
    """The sphere_md side, in this (fresh) process: one sweep, timed."""
    started = time.perf_counter()
    os.environ["SPHERE_MD_CACHE_DIR"] = "off"
    import numpy as np

    import sphere_md as sm
    from sphere_md.compile_cache import compile_time

    imported = time.perf_counter()
    marks = []
    params = sm.Params(latitude=math.radians(LATITUDE_DEG))
    with compile_time() as compiled:
        t0 = time.perf_counter()
        ds = sm.sweep(params, list(RADII), [N], replicas=REPLICAS, seed=0, steps=WARMUP + steps, dt=DT,
                      record_every=RECORD_EVERY, speed=1.0, dtype=np.float32, chunk_steps=WARMUP,
                      callback=lambda partial: marks.append(time.perf_counter()))
        t_end = time.perf_counter()
    status = ds.attrs.get("status")
    timed = t_end - marks[0]
    members = len(RADII) * REPLICAS
    return dict(status=str(status), members=members, n=N, steps=steps, warmup=WARMUP, imports_s=imported - started,
                sweep_call_s=t_end - t0, first_chunk_s=marks[0] - t0, timed_s=timed,
                compile_s=compiled.seconds, programs_compiled=compiled.programs,
                particle_steps_per_s=members * N * steps / timed,
                final_contacts=float(np.mean(ds["n_contacts"].values[..., -1])),
                process_s=time.perf_counter() - started)


def bench_sphere_md(steps: int) -> dict:
    env = child_env(os.path.dirname(HERE), SPHERE_MD_CACHE_DIR="off")
    start = time.perf_counter()
    done = subprocess.run([sys.executable, __file__, "--child", "--steps", str(steps)], env=env, capture_output=True,
                          text=True, timeout=3600)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-2000:])
    out = json.loads(done.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = wall
    return out


def _one_lammps(args):
    env, lmp, workdir, radius, replica, steps = args
    length, width = 2 * math.pi * radius, 2 * radius * math.radians(LATITUDE_DEG)
    path = os.path.join(workdir, f"member_{radius:g}_{replica}.in")
    with open(path, "w") as handle:
        handle.write(_LAMMPS_INPUT.format(length=length, width=width, n=N, seed=12345 + 17 * replica + int(radius),
                                          warmup=WARMUP, timed=steps))
    start = time.perf_counter()
    done = subprocess.run([lmp, "-in", path, "-log", "none", "-nocite"], env=env, capture_output=True, text=True,
                          timeout=3600, cwd=workdir)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"LAMMPS failed (rc {done.returncode}): {done.stderr[-400:]}")
    loops = [line for line in done.stdout.splitlines() if line.startswith("Loop time of")]
    return dict(radius=radius, replica=replica, loop_s=float(loops[-1].split()[3]), process_s=wall)


def bench_lammps(steps: int) -> dict:
    found, why = lammps_env()
    if found is None:
        return dict(skipped=why)
    env, lmp, _ = found
    with tempfile.TemporaryDirectory() as workdir:
        jobs = [(env, lmp, workdir, r, k, steps) for r in RADII for k in range(REPLICAS)]
        start = time.perf_counter()
        with ThreadPoolExecutor(2) as pool:
            members = list(pool.map(_one_lammps, jobs))
        wall = time.perf_counter() - start
    loop = sum(m["loop_s"] for m in members)
    return dict(members=members, loop_sum_s=loop, wall_two_at_a_time_s=wall,
                particle_steps_per_s=len(members) * N * steps / (loop / 2))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(HERE, "ensemble_vs_lammps.json"))
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.steps)))
        return 0
    lammps = bench_lammps(args.steps)
    sphere = bench_sphere_md(args.steps)
    result = dict(command="python benchmarks/ensemble_vs_lammps.py", machine=platform.machine(),
                  cores=os.cpu_count(), date=time.strftime("%Y-%m-%d"), radii=RADII, replicas=REPLICAS, n=N,
                  dt=DT, sphere_md=sphere, lammps=lammps)
    if "skipped" not in lammps:
        result["ratio_stepping"] = sphere["particle_steps_per_s"] / lammps["particle_steps_per_s"]
        result["ratio_end_to_end"] = lammps["wall_two_at_a_time_s"] / sphere["process_wall_s"]
    print(f"sphere_md: {sphere['particle_steps_per_s']:.3g} particle-steps/s over {args.steps} steps "
          f"({sphere['timed_s']:.1f} s), compiling {sphere['compile_s']:.1f} s, process {sphere['process_wall_s']:.1f} s")
    if "skipped" in lammps:
        print(f"LAMMPS skipped: {lammps['skipped']}")
    else:
        print(f"LAMMPS, 16 members two at a time: {lammps['particle_steps_per_s']:.3g} particle-steps/s (loop time "
              f"{lammps['loop_sum_s']:.1f} s summed), all 16 processes {lammps['wall_two_at_a_time_s']:.1f} s")
        print(f"sphere_md / LAMMPS: stepping {result['ratio_stepping']:.2f}, end to end {result['ratio_end_to_end']:.2f}")
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
