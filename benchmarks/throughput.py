"""Throughput benchmark: sphere_md on the sphere vs jax-md's flat NVE vs LAMMPS gran/hooke, in one process.

    python benchmarks/throughput.py OUT_DIR [--sizes 1000,4000,16000,64000] [--repeats 3] [--no-lammps] [--quick] ...

Measures particle-steps per second (N * steps / wall time of a jitted chunk of steps; median of ``--repeats``
after a warm-up chunk, compile time reported separately; the timed chunks of (a) and (b) alternate, a b a b ..., so
that their ratio comes from the same minutes of a shared machine's load) for, at each N:

  (a) sphere_md: N disks on the sphere, band +-45 deg, area fraction ``--area-fraction``, the full contact model
      (linear spring, normal dashpot, Coulomb-capped shear, soft walls with dashpots, gravity), geodesic velocity
      Verlet, through the package's own run loop (sphere_md.simulation.advance: the neighbor list updated at every
      force evaluation, guards on, one record per chunk), dt = 1e-3, float32 unless ``--dtype
      float64``.  The list's overflow flag is checked after every chunk; an overflowed chunk is redone with a
      re-allocated list (counted), as ``simulate`` does.
  (b) jax-md: its own flat 2D soft-sphere NVE (space.periodic, energy.soft_sphere_neighbor_list with its default
      format, simulate.nve, the neighbor list updated every step), same N and number density (box = the flat
      strip below with y periodic too), epsilon = K_n so the spring matches.
  (c) LAMMPS (optional ``bench`` extra: the lammps and mpich wheels): pair gran/hooke in 2D on the flat strip
      (x periodic, length 2 pi R_s; frictionless granular walls at y = +-R_s L; gravity -y; friction mu), 1 MPI
      rank, 1 OpenMP thread, in a subprocess whose LD_LIBRARY_PATH holds mpich's libmpi.  gamma_n = gamma_t =
      2 * 25 because LAMMPS damps with m_eff = m/2 where sphere_md uses m_e = m.  LAMMPS also integrates disk spin
      (nve/sphere), which sphere_md's model has not.  Skipped, with the reason in the JSON, if it cannot run.

Also: the all-pairs run loop (``pairs="all"``) next to the neighbor-list one at small N (``--allpairs-sizes``):
the crossover behind ``pairs="auto"``; the ensemble throughput (``--ensemble`` members of ``--ensemble-n`` disks,
sphere_md.ensembles.advance_members: vmapped, capacities shared, the members rebuilding together); a breakdown
of the step at ``--profile-n`` (integrator step, pair loop, walls, drift, list check, rebuild) and optionally a
jax.profiler trace (``--trace``); the fitted exponent of time per step vs N (sizes >= 4000 when there are two,
else all).  Results: OUT_DIR/throughput.json and OUT_DIR/throughput.png; the table is printed.
``--quick``: N in {1000, 4000, 16000}, smaller chunks, the ensemble at 16 x 250, the profile at 4000, no memory
run (a check that everything works, minutes instead of most of an hour).

LAMMPS runs in a child process of ``--lammps-python`` (default: this interpreter), which must have the
``lammps`` and ``mpich`` wheels (``pip install -e '.[bench]'``, or a separate virtualenv); the child's
LD_LIBRARY_PATH gets the folder of mpich's libmpi.so.12, which the lammps wheel links against but does not find
on its own.
``--memory N`` runs sphere_md at N disks in a child process and reports its peak resident memory (and XLA's
buffer sizes for the compiled chunk).  Not a test: the numbers depend on the machine and on its load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

LATITUDE_DEG = 45.0
DT = 1e-3
SKIN = 0.3


def parse_sizes(text: str) -> list[int]:
    return [int(float(x)) for x in text.split(",") if x.strip()]


def steps_for(n: int, target: float) -> int:
    """Steps per timed chunk: about ``target`` particle-steps, between 50 and 2000, a multiple of 10."""
    return int(max(50, min(2000, round(target / n / 10) * 10)))


# --- systems ---------------------------------------------------------------------------------------------

def sphere_radius(n: int, area_fraction: float) -> float:
    """R such that n unit disks cover ``area_fraction`` of the band +-LATITUDE_DEG (area 4 pi R^2 sin L)."""
    return math.sqrt(n * math.pi / 4 / (area_fraction * 4 * math.pi * math.sin(math.radians(LATITUDE_DEG))))


def number_density(n: int, area_fraction: float) -> float:
    r = sphere_radius(n, area_fraction)
    return n / (4 * math.pi * r * r * math.sin(math.radians(LATITUDE_DEG)))


def strip_radius(n: int, density: float) -> float:
    """R_s of the flat strip (length 2 pi R_s, width 2 R_s L) holding n disks at ``density``."""
    return math.sqrt(n / (density * 4 * math.pi * math.radians(LATITUDE_DEG)))


_PLACEMENTS: dict = {}


def placement(n: int, area_fraction: float, flat: bool, seed: int = 0):
    """(theta, phi, v_theta, v_phi) of a random non-overlapping state (cached per process)."""
    key = (n, area_fraction, flat, seed)
    if key not in _PLACEMENTS:
        from sphere_md.initial import place_disks, random_velocities
        from sphere_md.params import Params

        radius = strip_radius(n, number_density(n, area_fraction)) if flat else sphere_radius(n, area_fraction)
        params = Params(radius=radius, latitude=math.radians(LATITUDE_DEG), flat=flat)
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        theta, phi = place_disks(params, n, rng)
        v_theta, v_phi = random_velocities(params, theta, rng, 1.0, zero_momentum=True)
        _PLACEMENTS[key] = (radius, theta, phi, v_theta, v_phi, time.perf_counter() - t0)
    return _PLACEMENTS[key]


def timed_chunks(run, state, repeats: int):
    """Compile+first chunk time, then ``repeats`` timed chunks (each continues from the last): (first, times, state)."""
    return timed_interleaved([(run, state)], repeats)[0]


def timed_interleaved(programs, repeats: int):
    """:func:`timed_chunks` for several (run, state) programs at once, their timed chunks taken in turn (a, b, a,
    b, ...) after each one's compile+first chunk, so that the machine's load changes alike for all of them (the
    ratios a/b are then from the same minutes).  Returns [(first, times, state)] in the order given."""
    import jax

    firsts, states = [], []
    for run, state in programs:
        t0 = time.perf_counter()
        states.append(jax.block_until_ready(run(state)))
        firsts.append(time.perf_counter() - t0)
    times = [[] for _ in programs]
    for _ in range(repeats):
        for k, (run, _) in enumerate(programs):
            t0 = time.perf_counter()
            states[k] = jax.block_until_ready(run(states[k]))
            times[k].append(time.perf_counter() - t0)
    return list(zip(firsts, times, states, strict=True))


def summary(n, steps, first, times, **extra):
    med = statistics.median(times)
    return dict(n=n, steps_per_chunk=steps, chunk_times_s=times, median_s=med, time_per_step_s=med / steps,
                particle_steps_per_s=n * steps / med, compile_s=max(first - med, 0.0), **extra)


# --- (a) sphere_md ---------------------------------------------------------------------------------------

def sphere_system(n, area_fraction, dtype, flat=False):
    """(params, state) of the benchmark system for sphere_md."""
    import jax.numpy as jnp

    from sphere_md.params import Params
    from sphere_md.state import make_state

    radius, theta, phi, v_theta, v_phi, _ = placement(n, area_fraction, flat)
    params = Params(radius=radius, latitude=math.radians(LATITUDE_DEG), flat=flat).astype(dtype)
    state = make_state(theta, phi, v_theta, v_phi, dtype=dtype)
    del jnp
    return params, state


def sphere_program(params, state, pairs, steps, records=1):
    """(carry, run) of sphere_md's own run loop: ``run(carry)`` advances ``steps`` steps with the jitted
    :func:`sphere_md.simulation.advance` (guards on, ``records`` records in the chunk), checks the neighbor list's
    overflow flag and redoes the chunk with a re-allocated list if set, exactly as ``simulate`` does."""
    import jax
    import jax.numpy as jnp

    from sphere_md import neighbors, simulation
    dtype = state.theta.dtype
    nbrs = None
    t_alloc = time.perf_counter()
    if pairs == "neighbor":
        pos, _ = params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)
        nbrs = jax.block_until_ready(neighbors.allocate(pos, state.active, state.diameter, params, skin=SKIN))
    t_alloc = time.perf_counter() - t_alloc
    carry = simulation._initial_carry_jit(state, params, "verlet", 0.0, neighbors=nbrs)
    dt, t0 = jnp.asarray(DT, dtype), jnp.asarray(0.0, dtype)
    info = dict(redone=0, allocate_s=t_alloc)

    def run(c):
        _, (out, _), redone = simulation.until_fits(
            lambda start: simulation.advance(start, params, dt, t0, integrator="verlet", n_records=records,
                                             record_every=steps // records),
            c, lambda start, outputs: simulation.regrow_neighbors(start, outputs[0], params, "verlet"))
        info["redone"] += redone
        return out

    return carry, run, info


def bench_sphere(n, area_fraction, dtype, repeats, steps, pairs="neighbor"):
    """(a): particle-steps/s of sphere_md's run loop (simulation.advance: the real integrator, guards, records)."""
    run, carry, finish = sphere_setup(n, area_fraction, dtype, repeats, steps, pairs)
    return finish(*timed_chunks(run, carry, repeats))


def sphere_setup(n, area_fraction, dtype, repeats, steps, pairs="neighbor"):
    """(run, carry, finish) of (a): time ``run`` from ``carry``, then ``finish(first, times, carry)`` is the summary."""
    params, state = sphere_system(n, area_fraction, dtype)
    carry, run, info = sphere_program(params, state, pairs, steps)
    builds0 = int(carry.neighbors.n_builds) if carry.neighbors is not None else 0
    contact_builds0 = int(carry.neighbors.n_contact_builds) if carry.neighbors is not None else 0

    def finish(first, times, carry):
        extra = dict(pairs=pairs, radius=float(params.radius), allocate_s=info["allocate_s"],
                     redone_chunks=info["redone"], steps_total=steps * (repeats + 1))
        if carry.neighbors is not None:
            nb = carry.neighbors
            extra.update(builds_total=int(nb.n_builds) - builds0, grid=list(nb.grid), cell_capacity=nb.cell_capacity,
                         max_neighbors=nb.max_neighbors, max_pairs=nb.max_pairs,
                         contact_capacity=nb.contact_capacity,
                         contact_builds_total=int(nb.n_contact_builds) - contact_builds0,
                         max_contact_count=int(nb.max_contact_count))
        return summary(n, steps, first, times, **extra)

    return run, carry, finish


def bench_ensemble(members, n, area_fraction, dtype, repeats, steps, pairs="neighbor"):
    """``members`` systems of n disks (radii differing by a few %), vmapped by sphere_md.ensembles (shared list)."""
    import jax
    import jax.numpy as jnp

    from sphere_md import ensembles, neighbors, simulation
    from sphere_md.params import Params
    from sphere_md.state import make_state

    base_radius, theta, phi, v_theta, v_phi, _ = placement(n, area_fraction, False)
    scale = 1.0 + 0.02 * np.arange(members) / max(members - 1, 1)       # larger bands: same placement fits
    params = Params(radius=jnp.asarray(base_radius * scale, dtype), latitude=math.radians(LATITUDE_DEG)).astype(dtype)
    params = neighbors._ensemble_params(params, members)
    rng = np.random.default_rng(1)
    states = [make_state(theta, phi, v_theta * s, v_phi * s, dtype=dtype) for s in rng.uniform(0.8, 1.2, members)]
    state = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
    nbrs = None
    if pairs == "neighbor":
        nbrs = neighbors.allocate(ensembles._embedded_members(state, params), state.active, state.diameter, params,
                                  skin=SKIN)
    dt, t0 = jnp.asarray(DT, dtype), jnp.asarray(0.0, dtype)
    carry = ensembles._initial_members(state, params, "verlet", t0, nbrs)
    options = dict(integrator="verlet", n_records=1, record_every=steps, trajectory=False, guards=True)
    redone = 0

    def run(c):
        nonlocal redone
        _, (out, _), times = simulation.until_fits(
            lambda start: ensembles.advance_members(start, params, dt, t0, **options), c,
            lambda start, outputs: simulation.regrow_neighbors(start, outputs[0], params, "verlet", batched=True))
        redone += times
        return out

    first, times, carry = timed_chunks(run, carry, repeats)
    return summary(members * n, steps, first, times, members=members, n_per_member=n, pairs=pairs,
                   redone_chunks=redone)


def profile_sphere(n, area_fraction, dtype, steps, trace_dir=None):
    """Time per step of the parts of the sphere_md step (each in its own jitted scan of ``steps``)."""
    import jax
    import jax.numpy as jnp

    from sphere_md import forces, neighbors, simulation
    from sphere_md.integrators import verlet

    params, state = sphere_system(n, area_fraction, dtype)
    carry0, run, _ = sphere_program(params, state, "neighbor", steps)
    nbrs = carry0.neighbors
    carry = carry0.integrator
    act, diam, mass = state.active, state.diameter, state.mass
    dt = jnp.asarray(DT, dtype)

    def scan(body, init):
        return jax.jit(lambda x: jax.lax.scan(lambda c, _: (body(c), None), x, None, length=steps)[0]), init

    def nudge(c, x):
        # The result feeds back into both the positions and the velocities, so XLA can hoist nothing out of the
        # scan (a part that only read constant positions would have its geometry computed once).
        return verlet.VerletCarry(c.pos + 1e-12 * x, c.vel + 1e-12 * x, c.accel, c.dissipated_power,
                                  c.injected_power, c.active, c.diameter, c.mass)

    parts = {
        "integrator step, list fixed (pairs + walls + gravity + drift + kicks)": scan(
            lambda c: verlet.step(c, params, 0.0, dt, neighbors=nbrs)[0], carry),
        "integrator step, all pairs": scan(lambda c: verlet.step(c, params, 0.0, dt)[0], carry) if n <= 1000 else None,
        "pair loop (all outputs)": scan(lambda c: nudge(c, sum(jnp.sum(x) for x in neighbors.neighbor_pairs(
            c.pos, c.vel, act, diam, mass, params, nbrs)[:3])), carry),
        "pair loop (force only)": scan(lambda c: nudge(c, neighbors.neighbor_pairs(
            c.pos, c.vel, act, diam, mass, params, nbrs)[0]), carry),
        "walls + gravity": scan(lambda c: nudge(c, forces.wall_terms(c.pos, c.vel, act, diam, mass, params, 0.0)[0]
                                               + params.surface.up_tangent(c.pos)), carry),
        "geodesic drift": scan(lambda c: verlet.VerletCarry(*params.surface.drift(c.pos, c.vel, c.accel, dt),
                                                            c.dissipated_power, c.injected_power, c.active,
                                                            c.diameter, c.mass), carry),
        "list check (no rebuild)": scan(lambda c: nudge(c, neighbors.needs_rebuild(nbrs, c.pos, act, params)), carry),
    }
    out = {}
    for name, part in parts.items():
        if part is None:
            continue
        fn, init = part
        jax.block_until_ready(fn(init))
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(init))
            best = min(best, time.perf_counter() - t0)
        out[name] = best / steps
    # the whole run loop (the list refreshed at each force evaluation, step, guards, one record)
    run(carry0)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        final = jax.block_until_ready(run(carry0))
        best = min(best, time.perf_counter() - t0)
    out["run loop step (simulation.advance)"] = best / steps
    rebuild = jax.jit(lambda nb, p: neighbors.rebuild(nb, p, act, params))
    jax.block_until_ready(rebuild(nbrs, carry.pos))
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(rebuild(nbrs, carry.pos))
        best = min(best, time.perf_counter() - t0)
    out["one rebuild"] = best
    out["rebuilds per step"] = (int(final.neighbors.n_builds) - int(nbrs.n_builds)) / steps
    if trace_dir:
        jax.profiler.start_trace(trace_dir)
        jax.block_until_ready(run(carry0))
        jax.profiler.stop_trace()
        out["trace_dir"] = trace_dir
    del simulation
    return out


# --- (b) jax-md ------------------------------------------------------------------------------------------

def bench_jaxmd(n, area_fraction, dtype, repeats, steps):
    """(b): jax-md's flat soft-sphere NVE with its neighbor list at the same N and number density."""
    run, state, finish = jaxmd_setup(n, area_fraction, dtype, repeats, steps)
    return finish(*timed_chunks(run, state, repeats))


def jaxmd_setup(n, area_fraction, dtype, repeats, steps):
    """(run, state, finish) of (b), as :func:`sphere_setup`."""
    import jax
    import jax.numpy as jnp
    from jax_md import energy, simulate, space

    from sphere_md.params import Params

    radius, theta, phi, v_theta, v_phi, _ = placement(n, area_fraction, True)
    lat = math.radians(LATITUDE_DEG)
    box = jnp.array([2 * math.pi * radius, 2 * radius * lat], dtype)
    x = radius * phi
    y = radius * (math.pi / 2 - theta) + radius * lat
    positions = jnp.asarray(np.stack([np.mod(x, float(box[0])), np.mod(y, float(box[1]))], -1), dtype)
    velocities = jnp.asarray(np.stack([v_phi, -v_theta], -1), dtype)
    k_n = float(Params().k_n)
    displacement, shift = space.periodic(box)
    neighbor_fn, energy_fn = energy.soft_sphere_neighbor_list(displacement, box, sigma=1.0, epsilon=k_n, alpha=2.0,
                                                              dr_threshold=SKIN)
    init_fn, apply_fn = simulate.nve(energy_fn, shift, dt=DT)
    nbrs = neighbor_fn.allocate(positions)
    sim = init_fn(jax.random.PRNGKey(0), positions, kT=0.0, neighbor=nbrs)
    sim = sim.set(momentum=velocities * sim.mass)

    @jax.jit
    def chunk(c):
        def body(x, _):
            s, nb = x
            s = apply_fn(s, neighbor=nb)
            return (s, nb.update(s.position)), None

        return jax.lax.scan(body, c, None, length=steps)[0]

    redone, extra = 0, 0

    def run(c):
        nonlocal redone, extra
        out = chunk(c)
        while bool(out[1].did_buffer_overflow):
            # a larger list each time (allocating at the same positions would give the same capacity again)
            redone += 1
            extra += 8
            out = chunk((c[0], neighbor_fn.allocate(c[0].position, extra_capacity=extra)))
        return out

    def finish(first, times, _):
        return summary(n, steps, first, times, redone_chunks=redone, extra_capacity=extra, format=str(nbrs.format),
                       box=[float(b) for b in box])

    return run, (sim, nbrs), finish


# --- (c) LAMMPS ------------------------------------------------------------------------------------------

_FIND_MPI = r"""
import importlib.metadata as md, importlib.util, json
out = {"lammps": importlib.util.find_spec("lammps") is not None, "libmpi": None}
try:
    libs = [str(f.locate().resolve()) for f in md.files("mpich") or () if "libmpi.so" in str(f)]
    out["libmpi"] = libs[0] if libs else ""
except md.PackageNotFoundError:
    pass
print(json.dumps(out))
"""


def lammps_env(python):
    """(env for a child process of ``python`` with mpich's libmpi on LD_LIBRARY_PATH, None) or (None, why not)."""
    try:
        found = json.loads(subprocess.run([python, "-c", _FIND_MPI], capture_output=True, text=True,
                                          timeout=120).stdout.strip().splitlines()[-1])
    except (OSError, IndexError, ValueError, subprocess.SubprocessError) as exc:
        return None, f"cannot ask {python} for lammps/mpich: {exc}"
    if not found["lammps"]:
        return None, f"the lammps wheel is not installed for {python} (pip install -e '.[bench]')"
    if found["libmpi"] is None:
        return None, f"the mpich wheel is not installed for {python} (pip install -e '.[bench]')"
    if not found["libmpi"]:
        return None, "no libmpi.so in the mpich wheel"
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = os.pathsep.join(
        [os.path.dirname(found["libmpi"])] + [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p])
    env["OMP_NUM_THREADS"] = "1"
    return env, None


_LAMMPS_CHILD = r"""
import json, sys, time
from lammps import lammps
cfg = json.load(open(sys.argv[1]))
lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
for line in cfg["setup"]:
    lmp.command(line)
lmp.command(f"run {cfg['steps']} pre yes post no")
times = []
for _ in range(cfg["repeats"]):
    t0 = time.perf_counter()
    lmp.command(f"run {cfg['steps']} pre no post no")
    times.append(time.perf_counter() - t0)
print(json.dumps({"times": times, "natoms": lmp.get_natoms()}))
"""


def bench_lammps(n, area_fraction, repeats, steps, workdir, python=sys.executable):
    """(c): LAMMPS pair gran/hooke on the flat strip (child process); None-valued result with the reason if it fails."""
    env, why = lammps_env(python)
    if env is None:
        return dict(n=n, skipped=why)
    from sphere_md.params import Params

    radius, theta, phi, v_theta, v_phi, _ = placement(n, area_fraction, True)
    p = Params()
    lat = math.radians(LATITUDE_DEG)
    length, half_width = float(2 * math.pi * radius), float(radius * lat)
    x = np.mod(radius * phi, length).tolist()              # Python floats: their repr is what LAMMPS reads
    y = (radius * (math.pi / 2 - theta)).tolist()
    v_x, v_y = np.asarray(v_phi).tolist(), (-np.asarray(v_theta)).tolist()
    density = 1.0 / (4.0 / 3.0 * math.pi * 0.125)           # LAMMPS's sphere mass rule -> mass 1 for d = 1
    data = os.path.join(workdir, f"strip_{n}.data")
    with open(data, "w") as f:
        f.write(f"sphere_md benchmark strip\n\n{n} atoms\n1 atom types\n\n0 {length!r} xlo xhi\n"
                f"{-half_width - 1.0!r} {half_width + 1.0!r} ylo yhi\n-0.5 0.5 zlo zhi\n\nAtoms # sphere\n\n")
        for i in range(n):
            f.write(f"{i + 1} 1 1.0 {density!r} {x[i]!r} {y[i]!r} 0.0\n")
        f.write("\nVelocities\n\n")
        for i in range(n):
            f.write(f"{i + 1} {v_x[i]!r} {v_y[i]!r} 0.0 0.0 0.0 0.0\n")
    k_n, g_n, g_s, mu = float(p.k_n), 2 * float(p.gamma_n), 2 * float(p.gamma_s), float(p.mu)
    from sphere_md.params import wall_damping

    g_w = float(wall_damping(p))  # LAMMPS walls damp with m_eff = m: the same gamma as sphere_md's walls
    setup = [
        "units lj", "dimension 2", "atom_style sphere", "boundary p f p", "comm_modify vel yes",
        f"read_data {data}",
        f"pair_style gran/hooke {k_n} 0.0 {g_n} {g_s} {mu} 1", "pair_coeff * *",
        f"neighbor {SKIN} bin", "neigh_modify delay 0 every 1 check yes",
        "fix integrate all nve/sphere", "fix gravity all gravity 1.0 vector 0 -1 0",
        f"fix walls all wall/gran hooke {k_n} 0.0 {g_w} 0.0 0.0 0 yplane {-half_width!r} {half_width!r}",
        "fix flat all enforce2d", f"timestep {DT}", "thermo 0",
    ]
    cfg = os.path.join(workdir, f"lammps_{n}.json")
    with open(cfg, "w") as f:
        json.dump(dict(setup=setup, steps=steps, repeats=repeats), f)
    script = os.path.join(workdir, "lammps_child.py")
    with open(script, "w") as f:
        f.write(_LAMMPS_CHILD)
    t0 = time.perf_counter()
    proc = subprocess.run([python, script, cfg], env=env, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return dict(n=n, skipped=f"LAMMPS failed (rc {proc.returncode}): {proc.stderr.strip()[-400:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    return summary(n, steps, 0.0, result["times"], process_wall_s=wall, natoms=result["natoms"])


# --- memory ----------------------------------------------------------------------------------------------

_MEMORY_CHILD = r"""
import json, resource, sys
sys.path.insert(0, sys.argv[3])
import throughput as tp
import jax, jax.numpy as jnp
from sphere_md import simulation
n, dtype = int(sys.argv[1]), jnp.dtype(sys.argv[2])
params, state = tp.sphere_system(n, float(sys.argv[4]), dtype)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
carry, run, _ = tp.sphere_program(params, state, "neighbor", 100, records=2)
dt, t0 = jnp.asarray(tp.DT, dtype), jnp.asarray(0.0, dtype)
compiled = simulation.advance_program().lower(carry, params, dt, t0, integrator="verlet", n_records=2,
                                              record_every=50).compile()
mem = compiled.memory_analysis()
out = jax.block_until_ready(run(carry))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps(dict(n=n, peak_rss_mb=peak / 1024, rss_before_jax_work_mb=before / 1024,
                      xla_temp_mb=getattr(mem, "temp_size_in_bytes", 0) / 2**20,
                      xla_argument_mb=getattr(mem, "argument_size_in_bytes", 0) / 2**20,
                      max_neighbors=out.neighbors.max_neighbors, fault=int(out.fault),
                      overflow=bool(out.neighbors.overflow))))
"""


def measure_memory(n, area_fraction, dtype_name, workdir):
    script = os.path.join(workdir, "memory_child.py")
    with open(script, "w") as f:
        f.write(_MEMORY_CHILD)
    here = os.path.dirname(os.path.abspath(__file__))
    proc = subprocess.run([sys.executable, script, str(n), dtype_name, here, str(area_fraction)],
                          capture_output=True, text=True, timeout=3600)
    if proc.returncode != 0:
        return dict(n=n, failed=proc.stderr.strip()[-400:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --- report ----------------------------------------------------------------------------------------------

def fit_exponent(rows):
    """Slope of log(time per step) vs log(N) over sizes >= 4000 if two or more, else over all sizes."""
    rows = [r for r in rows if "time_per_step_s" in r]
    big = [r for r in rows if r["n"] >= 4000]
    use = big if len(big) >= 2 else rows
    if len(use) < 2:
        return None
    slope = np.polyfit(np.log([r["n"] for r in use]), np.log([r["time_per_step_s"] for r in use]), 1)[0]
    return dict(exponent=float(slope), sizes=[r["n"] for r in use])


def crossover(allpairs, neighbor_small):
    """Smallest N at which the neighbor-list step is faster than all-pairs (None if never in the range)."""
    by_n = {r["n"]: r for r in neighbor_small}
    for r in sorted(allpairs, key=lambda r: r["n"]):
        other = by_n.get(r["n"])
        if other and other["particle_steps_per_s"] > r["particle_steps_per_s"]:
            return r["n"]
    return None


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    series = [("sphere_md (sphere, neighbor list)", results["sphere_md"], "o-"),
              ("sphere_md all pairs", results["sphere_md_allpairs"], "s--"),
              ("sphere_md neighbor list, small N", results["sphere_md_small"], "o:"),
              ("jax-md flat NVE", results["jax_md"], "^-"), ("LAMMPS gran/hooke", results["lammps"], "v-")]
    for label, rows, style in series:
        rows = [r for r in rows if "particle_steps_per_s" in r]
        if not rows:
            continue
        ns = [r["n"] for r in rows]
        ax1.loglog(ns, [r["particle_steps_per_s"] for r in rows], style, label=label)
        ax2.loglog(ns, [r["time_per_step_s"] for r in rows], style, label=label)
    ax1.set_xlabel("N")
    ax1.set_ylabel("particle-steps / s")
    ax1.legend(fontsize=8)
    ax1.grid(True, which="both", alpha=0.3)
    exp = results.get("exponent")
    ax2.set_title(f"time/step ~ N^{exp['exponent']:.2f} (sphere_md)" if exp else "time per step")
    ax2.set_xlabel("N")
    ax2.set_ylabel("seconds / step")
    ax2.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"{results['machine']['processor']}, {results['machine']['cpus']} CPUs, {results['config']['dtype']}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def table(results) -> str:
    by = {k: {r["n"]: r for r in results[k]} for k in ("sphere_md", "jax_md", "lammps")}
    lines = [f"{'N':>7} {'sphere_md':>12} {'jax-md':>12} {'LAMMPS':>12} {'a/b':>6} {'a/c':>6} "
             f"{'ms/step':>8} {'compile s':>9} {'builds/step':>11}"]
    for n in sorted(by["sphere_md"]):
        a = by["sphere_md"][n]
        b = by["jax_md"].get(n, {})
        c = by["lammps"].get(n, {})
        pa, pb, pc = a.get("particle_steps_per_s"), b.get("particle_steps_per_s"), c.get("particle_steps_per_s")

        def fmt(x):
            return f"{x:12.3g}" if x else f"{'-':>12}"

        def ratio(x, y):
            return f"{x / y:6.2f}" if x and y else f"{'-':>6}"

        lines.append(f"{n:7d} {fmt(pa)} {fmt(pb)} {fmt(pc)} {ratio(pa, pb)} {ratio(pa, pc)} "
                     f"{1e3 * a['time_per_step_s']:8.3f} {a['compile_s']:9.1f} "
                     f"{a['builds_total'] / a['steps_total']:11.4f}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="output folder (created)")
    ap.add_argument("--sizes", default="1000,4000,16000,64000", help="comma-separated N (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=3, help="timed chunks per measurement, after one warm-up")
    ap.add_argument("--target", type=float, default=2e6, help="particle-steps per chunk (sets steps per chunk)")
    ap.add_argument("--area-fraction", type=float, default=0.6)
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--no-jaxmd", action="store_true")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--allpairs-sizes", default="250,500,1000,2000", help="N for the all-pairs comparison ('' = none)")
    ap.add_argument("--ensemble", type=int, default=16, help="members of the ensemble measurement (0 = none)")
    ap.add_argument("--ensemble-n", type=int, default=1000, help="disks per ensemble member")
    ap.add_argument("--profile-n", type=int, default=16000, help="N of the step breakdown (0 = none)")
    ap.add_argument("--trace", action="store_true", help="also write a jax.profiler trace of the step (OUT/trace)")
    ap.add_argument("--memory", type=int, default=100000, help="measure peak memory at this N in a child process "
                    "(0 = none; default %(default)s)")
    ap.add_argument("--lammps-python", default=sys.executable,
                    help="python interpreter with the lammps and mpich wheels (default: this one)")
    ap.add_argument("--quick", action="store_true", help="a smaller run (see the module docstring)")
    args = ap.parse_args(argv)
    if args.quick:
        args.sizes, args.target, args.allpairs_sizes = "1000,4000,16000", min(args.target, 5e5), "250,500,1000,2000"
        args.ensemble_n, args.profile_n, args.memory = 250, 4000, 0

    if args.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    import jax
    import jax.numpy as jnp

    dtype = jnp.dtype(args.dtype)
    os.makedirs(args.out, exist_ok=True)
    workdir = tempfile.mkdtemp(prefix="sphere_md_bench_")
    sizes = parse_sizes(args.sizes)
    results = dict(
        machine=dict(processor=platform.processor() or platform.machine(), platform=platform.platform(),
                     cpus=os.cpu_count(), jax=jax.__version__, backend=jax.default_backend(),
                     load_average=os.getloadavg()),
        config=dict(sizes=sizes, repeats=args.repeats, area_fraction=args.area_fraction, dtype=args.dtype, dt=DT,
                    skin=SKIN, latitude_deg=LATITUDE_DEG,
                    number_density=[number_density(n, args.area_fraction) for n in sizes]),
        sphere_md=[], jax_md=[], lammps=[], sphere_md_allpairs=[], sphere_md_small=[], placement_s={})
    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)
        # the JSON so far after every stage, so that an interrupted run keeps what it measured
        with open(os.path.join(args.out, "throughput.json"), "w") as f:
            json.dump(dict(results, partial=True), f, indent=1, default=float)

    for n in sizes:
        steps = steps_for(n, args.target)
        log(f"N={n}: placing (sphere and strip)")
        placement(n, args.area_fraction, False)
        if not (args.no_jaxmd and args.no_lammps):
            placement(n, args.area_fraction, True)
        results["placement_s"][n] = [placement(n, args.area_fraction, f)[-1] for f in (False, True)
                                     if (n, args.area_fraction, f, 0) in _PLACEMENTS]
        # (a) and (b) in one interleaved timing: their chunks alternate, so that a/b comes from the same minutes
        programs = [sphere_setup(n, args.area_fraction, dtype, args.repeats, steps)]
        if not args.no_jaxmd:
            programs.append(jaxmd_setup(n, args.area_fraction, dtype, args.repeats, steps))
        timed = timed_interleaved([(run, state) for run, state, _ in programs], args.repeats)
        r = programs[0][2](*timed[0])
        results["sphere_md"].append(r)
        log(f"  sphere_md  {r['particle_steps_per_s']:.3g} particle-steps/s ({steps} steps/chunk)")
        if not args.no_jaxmd:
            r = programs[1][2](*timed[1])
            results["jax_md"].append(r)
            log(f"  jax-md     {r['particle_steps_per_s']:.3g} particle-steps/s")
        del programs, timed
        if not args.no_lammps:
            r = bench_lammps(n, args.area_fraction, args.repeats, max(steps, 500), workdir, args.lammps_python)
            results["lammps"].append(r)
            log(f"  LAMMPS     {r.get('particle_steps_per_s', 0):.3g} particle-steps/s {r.get('skipped', '')}")
        jax.clear_caches()

    for n in parse_sizes(args.allpairs_sizes):
        steps = steps_for(n, args.target / 4)
        r = bench_sphere(n, args.area_fraction, dtype, args.repeats, steps, pairs="all")
        results["sphere_md_allpairs"].append(r)
        q = bench_sphere(n, args.area_fraction, dtype, args.repeats, steps, pairs="neighbor")
        results["sphere_md_small"].append(q)
        log(f"N={n}: all pairs {r['particle_steps_per_s']:.3g}, neighbor list {q['particle_steps_per_s']:.3g}")
    results["allpairs_crossover_n"] = crossover(results["sphere_md_allpairs"], results["sphere_md_small"])

    if args.ensemble:
        steps = steps_for(args.ensemble * args.ensemble_n, args.target)
        r = bench_ensemble(args.ensemble, args.ensemble_n, args.area_fraction, dtype, args.repeats, steps)
        results["ensemble"] = r
        log(f"ensemble {args.ensemble} x {args.ensemble_n}: {r['particle_steps_per_s']:.3g} particle-steps/s")

    if args.profile_n:
        trace = os.path.join(os.path.abspath(args.out), "trace") if args.trace else None
        results["profile"] = dict(n=args.profile_n, seconds_per_step=profile_sphere(
            args.profile_n, args.area_fraction, dtype, 100, trace))
        log("profile: " + ", ".join(f"{k} {1e3 * v:.3f} ms" if isinstance(v, float) and k != "rebuilds per step"
                                    else f"{k} {v}" for k, v in results["profile"]["seconds_per_step"].items()))

    if args.memory:
        results["memory"] = measure_memory(args.memory, args.area_fraction, args.dtype, workdir)
        log(f"memory at N={args.memory}: {results['memory']}")

    results["exponent"] = fit_exponent(results["sphere_md"])
    results["wall_s"] = time.perf_counter() - t_start
    with open(os.path.join(args.out, "throughput.json"), "w") as f:
        json.dump(results, f, indent=1, default=float)
    plot(results, os.path.join(args.out, "throughput.png"))
    print(table(results))
    if results["exponent"]:
        print(f"time/step ~ N^{results['exponent']['exponent']:.3f} over N = {results['exponent']['sizes']}")
    print(f"all-pairs/neighbor crossover: N = {results['allpairs_crossover_n']}")
    print(f"wrote {args.out}/throughput.json and throughput.png ({results['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
