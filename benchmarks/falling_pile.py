"""The workload users run: disks falling into a pile, sphere_md through `simulate` against LAMMPS at equal cores.

    python benchmarks/falling_pile.py OUT_DIR [--sizes 4000,16000,64000] [--ranks 1,2] [--no-lammps]

At each N, number density 0.5 per d^2 on the band +-45 deg (R = 30, 60, 120 for N = 4000, 16 000, 64 000), the
disks placed at random (speed 1), gravity on, the paper's contact model, dt = 1e-3, float32:

  (a) sphere_md on the sphere, through :func:`sphere_md.simulate` (the code path of ``sphere-md run``: the
      capacities of sphere_md.capacities, the chunked run loop, guards on, a record every 500 steps): 8 500 steps
      in one call; the first 500 (placement, compilation, the start of the fall) are timed apart from the 8 000
      after them (from the callback after the first chunk to the return), the cold start (the call's whole wall
      time, compilation included, with the persistent cache off) beside them;
  (b) the same through sphere_md ``flat=True`` on the strip of the same width and length (the sphere's geometry
      cost apart from the implementation's);
  (c) LAMMPS gran/hooke on the flat analogue of the band (issue 21's input: units lj, 2d, box 2 pi R x 2 R L,
      create_atoms random with overlap 1.0, diameter 1 and area density 4 / pi so m = 1, pair gran/hooke 2000 NULL
      50 NULL 0.45 1 (LAMMPS damps with m_eff = m / 2, so 50 is the paper's 25), neighbor 0.3 bin, every 1 check
      yes, nve/sphere (LAMMPS also integrates spin), enforce2d, gravity along -y, wall/gran hooke at y = 0 and
      2 R L, timestep 1e-3; run 500, then run 8000 timed by its "Loop time"), with ``mpiexec -n K`` of the mpich
      wheel for each K of ``--ranks``.

Prints the table and writes OUT_DIR/falling_pile.json; particle-steps per second = N x 8000 / the timed wall
time, and the ratio to LAMMPS at equal cores (2 ranks on a 2-core machine: sphere_md's XLA uses both cores).
Also counts the run loop's compilations (JAX's log) and the list's redone chunks.  Not a test: the numbers depend
on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
os.environ.setdefault("SPHERE_MD_CACHE_DIR", "off")        # a cold start: compile time is part of the figure

LATITUDE_DEG = 45.0
DENSITY = 0.5
WARMUP, TIMED, RECORD_EVERY = 500, 8000, 500


def radius_for(n: int) -> float:
    """R with n / (4 pi R^2 sin L) = DENSITY."""
    return math.sqrt(n / (DENSITY * 4 * math.pi * math.sin(math.radians(LATITUDE_DEG))))


def strip_radius(n: int) -> float:
    """R_s of the strip 2 pi R_s x 2 R_s L at DENSITY."""
    return math.sqrt(n / (DENSITY * 4 * math.pi * math.radians(LATITUDE_DEG)))


class _CompileCounter(logging.Handler):
    def __init__(self):
        super().__init__()
        self.count = 0

    def emit(self, record):
        if "Finished XLA compilation of jit(scan_records)" in record.getMessage():
            self.count += 1


def bench_sphere_md(n: int, flat: bool, seed: int = 0) -> dict:
    import jax

    from sphere_md import simulate
    from sphere_md.initial import random_state
    from sphere_md.params import Params

    radius = strip_radius(n) if flat else radius_for(n)
    params = Params(radius=radius, latitude=math.radians(LATITUDE_DEG), flat=flat)
    t_place = time.perf_counter()
    state = random_state(params, n, seed=seed, speed=1.0, dtype=jax.numpy.float32)
    placed = time.perf_counter() - t_place
    counter = _CompileCounter()
    logger = logging.getLogger("jax")
    logger.addHandler(counter)
    previous = jax.config.jax_log_compiles
    jax.config.update("jax_log_compiles", True)
    marks = []
    start = time.perf_counter()
    try:
        result = simulate(params, state, steps=WARMUP + TIMED, dt=1e-3, record_every=RECORD_EVERY,
                          chunk_steps=RECORD_EVERY, pairs="neighbor",
                          callback=lambda _: marks.append(time.perf_counter()))
    finally:
        jax.config.update("jax_log_compiles", previous)
        logger.removeHandler(counter)
    end = time.perf_counter()
    timed = end - marks[0]
    return dict(n=n, flat=flat, radius=radius, status=result.status, placement_s=placed, cold_start_s=end - start,
                first_500_s=marks[0] - start, timed_s=timed, ms_per_step=1e3 * timed / TIMED,
                particle_steps_per_s=n * TIMED / timed, run_loop_compilations=counter.count,
                redone_chunks=result.neighbor_stats["redone_chunks"], builds=result.neighbor_stats["builds"],
                final_contacts=float(result.series["n_contacts"][-1]))


_LAMMPS_INPUT = """units lj
dimension 2
atom_style sphere
boundary p f p
comm_modify vel yes
region box block 0 {length!r} 0 {width!r} -0.5 0.5
create_box 1 box
create_atoms 1 random {n} {seed} NULL overlap 1.0 maxtry 1000
set type 1 diameter 1.0
set type 1 density 1.2732395
pair_style gran/hooke 2000.0 NULL 50.0 NULL 0.45 1
pair_coeff * *
neighbor 0.3 bin
neigh_modify delay 0 every 1 check yes
fix integrate all nve/sphere disc
fix flat all enforce2d
fix gravity all gravity 1.0 vector 0 -1 0
fix walls all wall/gran hooke 2000.0 NULL 50.0 NULL 0.0 0 yplane 0.0 {width!r}
timestep 0.001
thermo 0
run {warmup}
run {timed}
"""


def lammps_env():
    """(env with mpich's libmpi on LD_LIBRARY_PATH, lmp and mpiexec paths) or (None, why)."""
    import importlib.metadata as md

    try:
        files = md.distribution("mpich").files or []
        lammps_files = md.distribution("lammps").files or []
    except md.PackageNotFoundError as exc:
        return None, f"{exc.name} is not installed (pip install -e '.[bench]')"
    libmpi = [str(f.locate()) for f in files if os.path.basename(str(f)).startswith("libmpi.so")]
    mpiexec = [str(f.locate()) for f in files if os.path.basename(str(f)) == "mpiexec"]
    lmp = [str(f.locate()) for f in lammps_files if os.path.basename(str(f)) == "lmp"]
    if not (libmpi and mpiexec and lmp):
        return None, f"missing libmpi ({bool(libmpi)}), mpiexec ({bool(mpiexec)}) or lmp ({bool(lmp)})"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env["LD_LIBRARY_PATH"] = os.pathsep.join([os.path.dirname(libmpi[0])]
                                             + [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p])
    return (env, lmp[0], mpiexec[0]), None


def bench_lammps(n: int, ranks: int, workdir: str, seed: int = 1) -> dict:
    found, why = lammps_env()
    if found is None:
        return dict(n=n, ranks=ranks, skipped=why)
    env, lmp, mpiexec = found
    radius = radius_for(n)
    length, width = 2 * math.pi * radius, 2 * radius * math.radians(LATITUDE_DEG)
    path = os.path.join(workdir, f"pile_{n}.in")
    with open(path, "w") as handle:
        handle.write(_LAMMPS_INPUT.format(length=length, width=width, n=n, seed=seed + 12345, warmup=WARMUP,
                                          timed=TIMED))
    start = time.perf_counter()
    done = subprocess.run([mpiexec, "-n", str(ranks), lmp, "-in", path, "-log", "none", "-nocite"], env=env,
                          capture_output=True, text=True, timeout=3600, cwd=workdir)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        return dict(n=n, ranks=ranks, skipped=f"LAMMPS failed (rc {done.returncode}): {done.stderr[-400:]}")
    loops = [line for line in done.stdout.splitlines() if line.startswith("Loop time of")]
    timed = float(loops[-1].split()[3])
    return dict(n=n, ranks=ranks, radius=radius, strip_length=length, strip_width=width, timed_s=timed,
                ms_per_step=1e3 * timed / TIMED, particle_steps_per_s=n * TIMED / timed, process_wall_s=wall,
                loop_lines=loops)


def table(rows: list) -> str:
    lines = ["| N | R | sphere_md sphere (p-steps/s) | ms/step | compilations | cold start s | sphere_md strip "
             "| LAMMPS 1 rank | LAMMPS 2 ranks | sphere / LAMMPS at equal cores (2) | per core (vs 1 rank x 2) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        sphere, strip = row["sphere"], row.get("strip") or {}
        lam = {r["ranks"]: r for r in row.get("lammps", []) if "skipped" not in r}
        one, two = lam.get(1, {}).get("particle_steps_per_s"), lam.get(2, {}).get("particle_steps_per_s")

        def fmt(x, spec=".3g"):
            return "–" if x is None else format(x, spec)

        lines.append(
            f"| {row['n']} | {sphere['radius']:.0f} | {fmt(sphere['particle_steps_per_s'])} | "
            f"{fmt(sphere['ms_per_step'], '.2f')} | {sphere['run_loop_compilations']} | "
            f"{fmt(sphere['cold_start_s'], '.1f')} | {fmt(strip.get('particle_steps_per_s'))} | {fmt(one)} | "
            f"{fmt(two)} | {fmt(None if two is None else sphere['particle_steps_per_s'] / two, '.2f')} | "
            f"{fmt(None if one is None else sphere['particle_steps_per_s'] / (2 * one), '.2f')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--sizes", default="4000,16000,64000")
    parser.add_argument("--ranks", default="1,2")
    parser.add_argument("--no-lammps", action="store_true")
    parser.add_argument("--no-strip", action="store_true")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    import jax

    rows = []
    with tempfile.TemporaryDirectory() as work:
        for n in [int(float(s)) for s in args.sizes.split(",")]:
            row = dict(n=n, sphere=bench_sphere_md(n, flat=False))
            if not args.no_strip:
                row["strip"] = bench_sphere_md(n, flat=True)
            if not args.no_lammps:
                row["lammps"] = [bench_lammps(n, int(k), work) for k in args.ranks.split(",")]
            print(json.dumps(row), flush=True)
            rows.append(row)
    out = dict(machine=dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count(),
                            jax=jax.__version__, backend=jax.default_backend()),
               workload=dict(density=DENSITY, latitude_deg=LATITUDE_DEG, warmup_steps=WARMUP, timed_steps=TIMED,
                             dt=1e-3, dtype="float32"),
               rows=rows, table=table(rows))
    path = os.path.join(args.out, "falling_pile.json")
    with open(path + ".tmp", "w") as handle:
        json.dump(out, handle, indent=1)
    os.replace(path + ".tmp", path)
    print(out["table"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
