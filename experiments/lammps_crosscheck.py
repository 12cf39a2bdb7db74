"""Physics cross-check against LAMMPS on the flat strip (issue 9): the same disks, walls and initial state.

    python experiments/lammps_crosscheck.py OUT_DIR [--lammps-python PY] [--seeds 0-31] [--stat-time 30] ...

LAMMPS (the optional ``bench`` extra: the ``lammps`` and ``mpich`` wheels, in the interpreter ``--lammps-python``,
default $LAMMPS_PYTHON, else /tmp/lmpenv/bin/python if it exists, else this one; run as a child process with
mpich's libmpi on LD_LIBRARY_PATH, by benchmarks/throughput.py's ``lammps_env``) runs ``pair_style gran/hooke``
in 2D on the strip (x periodic with length 2 pi R, frictionless ``fix wall/gran hooke`` planes at y = +-R L,
``fix gravity`` along -y, ``fix nve``, ``fix enforce2d``, masses set to 1), and sphere_md runs
``Params(flat=True)`` (``sphere-md run --flat``) from the same random state (``sphere_md.initial.random_state``,
speed 1, zero net P_x), both in float64.  The two models are made identical term by term:

  * normal force   sphere_md F_n = K_n delta - m_e gamma_n ds/dt with m_e = 2 m_i m_j / (m_i + m_j) (= m);
                   gran/hooke damps with m_eff = m_i m_j / (m_i + m_j) (= m / 2), so LAMMPS gets 2 gamma_n.
                   Current LAMMPS (the wheel used here is 22 Jul 2025) clamps F_n >= 0 only with the
                   ``limit_damping`` keyword (``if (limit_damping && (ccel < 0.0)) ccel = 0.0`` in
                   pair_gran_hooke.cpp; older versions always clamped), so the paper's unclamped model is
                   LAMMPS's default and ``clamp_normal=True`` is ``limit_damping`` (on the pair and the walls).
  * shear          F_s = -min(m_e gamma_s |v_s|, mu |F_n|) v_s / |v_s| in both (LAMMPS: 2 gamma_s, xmu = mu,
                   dampflag 1, Kt = 0).  gran/hooke's sliding velocity includes the spin terms
                   (radius * omega); with ``fix nve`` (not nve/sphere) omega stays 0 and torques are ignored,
                   as in the paper's spin-free model.
  * walls          wall/gran damps with m_eff = m (an infinitely massive wall), like sphere_md's m gamma_w, so
                   LAMMPS gets gamma_w = sphere_md.params.wall_damping (the value for the chosen clamp law);
                   xmu = 0 (frictionless), Kt = 0.  A driven bottom wall (``drive_amplitude`` A, ``drive_frequency``
                   f) is ``wiggle y A 1/f``, whose y = lo + A - A cos(2 pi f tau) is sphere_md's
                   y = -R L - A sin(2 pi f t) for lo = -R L - A and t = tau + 1 / (4 f): sphere_md starts at t0 = 1/(4f).
  * integrator     LAMMPS's fix nve evaluates the dashpots at v_half; sphere_md's default ``verlet`` at the
                   second-order v_pred = v_half + (dt/2) a_old.  They differ by O(dt) per step, so the exact
                   comparison uses sphere_md's ``verlet-half`` (the fix nve scheme), and part 2 shows that
                   ``verlet`` and LAMMPS converge to the same trajectory as dt -> 0.
  * records        one LAMMPS ``run`` with a ``dump`` every record (%.17g, exact round trip): splitting it into
                   several ``run`` commands would recompute the forces at the full-step velocity at each start.

Three parts, written to OUT_DIR/lammps_crosscheck.json (all numbers) and OUT_DIR/summary.txt (the log):

  1. exact: seed ``--seeds[0]``, ``--exact-time`` (0.5) time units at ``--dt`` (1e-4), for the paper's model,
     the clamped one, and the paper's model with the driven bottom wall of part 3; KE(t) every ``--record``
     (0.01) and the positions at every record.  Reported: the relative KE difference |KE_s - KE_L| / KE_L,
     maximum over the records, and the largest position difference [d] (minimum image along x) at any record
     and at the end.  Pass: both below ``--tolerance`` (1e-6; for the positions 1e-6 d, i.e. relative to the
     disk diameter, stricter than relative to the strip length, 8 pi d).
  2. convergence of the default ``verlet`` (paper model, undriven): the same comparison at dt = 2, 1, 1/2, 1/4
     x ``--dt`` against LAMMPS at the same dt, with the fitted order of the difference in dt (1 expected: the
     two schemes differ by (dt/2) a_old in the dashpot velocity), and each code against itself at 2 dt
     (self-convergence).  The dashpot force jumps by m_e gamma_n |ds/dt| when a contact opens (physics.md
     section 2), so where a contact starts within a step gives every fixed-step scheme an O(dt) trajectory
     error, changing irregularly with dt: the self-convergence is first order for both integrators (sphere_md's
     v_pred is second order only between such events), hence no Richardson-extrapolated reference.
  3. statistics, in the steady state of the driven bed (bottom wall A = ``--drive-amplitude`` 0.25 d,
     f = ``--drive-frequency`` 2, so A (2 pi f)^2 / g = 39): ``--seeds`` (32) initial states, ``--stat-time`` (30)
     time units each, in LAMMPS (one run per seed) and in sphere_md (all seeds as members of one vmapped
     ensemble, sphere_md.ensembles.simulate_members) with ``verlet-half`` and with ``verlet``.  Round-off (for
     verlet-half) or the O(dt) integrator difference (verlet), amplified by the collisions, separates the two
     runs of a seed after a predictability horizon (reported per seed: the first time the relative KE
     difference exceeds 1e-6 and 1e-2); past it the two runs are two draws of the same random process.  For
     each of three observables, time-averaged over [``--stat-from`` (10), stat-time) in each run: the kinetic
     energy, the number of disk-disk contacts and the mean height of the disks, the per-seed paired difference
     D_s = X_s(sphere_md) - X_s(LAMMPS) has mean zero when both codes simulate the same dynamics (the two runs
     of a seed are exchangeable), so t = mean(D) / (sd(D) / sqrt(S)) follows Student's t with S - 1 degrees of
     freedom; each observable passes at |t| < 3 (p > 0.005 two-sided at S = 32).  Positive control (unless
     ``--no-control``): sphere_md with gamma_n, gamma_s halved, i.e. LAMMPS given the paper's gammas without
     the m_eff factor 2, must fail the same test; ``--controls clamped`` adds the other clamp law.

Units: m = g = d = 1, time in sqrt(d/g).  ``--quick``: 4 seeds of 14 time units, statistics from t = 8.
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
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_LAMMPS_PYTHON = os.environ.get("LAMMPS_PYTHON") or (
    "/tmp/lmpenv/bin/python" if os.path.exists("/tmp/lmpenv/bin/python") else sys.executable)


class LammpsUnavailable(RuntimeError):
    """The LAMMPS child cannot run (no wheel, no libmpi): the reason is the message."""


def lammps_env(python: str):
    """(environment, None) for a LAMMPS child of ``python``, or (None, why not): benchmarks/throughput.py's."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from throughput import lammps_env as find
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    if not os.path.exists(python):
        return None, f"no interpreter {python} (make one: python3 -m venv /tmp/lmpenv && " \
                     "/tmp/lmpenv/bin/pip install lammps mpich numpy; or set LAMMPS_PYTHON)"
    return find(python)


# --- the common system ---------------------------------------------------------------------------------

def strip_params(radius: float = 4.0, latitude_deg: float = 45.0, clamp_normal: bool = False, **changes):
    """sphere_md Params of the cross-check: the paper's contact constants on the flat strip, float64."""
    import jax
    import jax.numpy as jnp

    from sphere_md.params import Params

    jax.config.update("jax_enable_x64", True)
    return Params(radius=radius, latitude=math.radians(latitude_deg), flat=True, clamp_normal=clamp_normal,
                  **changes).astype(jnp.float64)


def initial_state(params, n: int, seed: int, speed: float = 1.0):
    """The random initial State (sphere_md.initial.random_state, zero net P_x), float64, disks of d = m = 1."""
    import jax.numpy as jnp

    from sphere_md.initial import random_state

    state = random_state(params, n, seed=seed, speed=speed, zero_momentum=True, dtype=jnp.float64)
    if not (np.all(np.asarray(state.mass) == 1.0) and np.all(np.asarray(state.diameter) == 1.0)):
        raise ValueError("the cross-check is written for equal disks (d = m = 1)")
    return state


def embedded(state, params):
    """(x, y) positions (N, 2) and (v_x, v_y) velocities (N, 2) on the strip, as sphere_md's forces see them."""
    from sphere_md.space import to_embedded

    pos, vel = to_embedded(state.theta, state.phi, state.v_theta, state.v_phi, params.radius, True)
    return np.asarray(pos)[:, :2], np.asarray(vel)[:, :2]


# --- sphere_md -----------------------------------------------------------------------------------------

def drive_phase(params) -> float:
    """sphere_md's start time 1 / (4 f) that puts its sine drive in phase with LAMMPS's wiggle (0 if undriven)."""
    return 0.25 / float(params.drive_frequency) if float(params.drive_amplitude) > 0 else 0.0


def run_sphere_md(params, state, dt: float, steps: int, record_every: int, integrator: str = "verlet-half",
                  positions: bool = True) -> dict:
    """sphere_md on the strip: {'time', 'ke', 'contacts' (records,), 'x' (records, N, 2) if ``positions``, 'wall_s'}.

    Times are counted from the start (a driven run starts at t0 = :func:`drive_phase`)."""
    from sphere_md.simulation import simulate

    start = drive_phase(params)
    t0 = time.perf_counter()
    result = simulate(params, state, steps=steps, dt=dt, record_every=record_every, integrator=integrator,
                      trajectory=positions, pairs="auto", t0=start)
    if result.status != "complete":
        raise RuntimeError(f"sphere_md run did not complete: {result.status}")
    out = dict(time=np.asarray(result.series["time"]) - start, ke=np.asarray(result.series["kinetic_energy"]),
               contacts=np.asarray(result.series["n_contacts"]), wall_s=time.perf_counter() - t0)
    if positions:
        out["x"] = strip_xy(result.series["trajectory_theta"], result.series["trajectory_phi"], params)
    return out


def run_sphere_md_members(params, states: list, dt: float, steps: int, record_every: int, integrator: str) -> dict:
    """All ``states`` at once (sphere_md.ensembles.simulate_members, one vmapped program): like
    :func:`run_sphere_md` with a leading member axis on 'ke', 'contacts' and 'x'."""
    import jax
    import jax.numpy as jnp

    from sphere_md.ensembles import simulate_members

    m, start = len(states), drive_phase(params)
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
    batched = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (m,)), params)
    t0 = time.perf_counter()
    result = simulate_members(batched, stacked, steps=steps, dt=dt, record_every=record_every, integrator=integrator,
                              t0=start, trajectory=True)
    if np.any(result.fault[:, 0] > 0):
        raise RuntimeError(f"a sphere_md member faulted: {result.fault.tolist()}")
    series = result.series
    return dict(time=np.asarray(series["time"]) - start, ke=np.asarray(series["kinetic_energy"]),
                contacts=np.asarray(series["n_contacts"]),
                x=strip_xy(series["trajectory_theta"], series["trajectory_phi"], params), wall_s=time.perf_counter() - t0)


def strip_xy(theta, phi, params):
    """Chart (theta, phi) -> strip (x, y) [d], as sphere_md.space.to_embedded maps them."""
    radius = float(params.radius)
    return np.stack([radius * np.asarray(phi), radius * (np.pi / 2 - np.asarray(theta))], axis=-1)


# --- LAMMPS --------------------------------------------------------------------------------------------

_CHILD = r"""
import json, sys
from lammps import lammps
lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
for line in json.load(sys.stdin):
    lmp.command(line)
print(json.dumps({"version": lmp.version(), "natoms": lmp.get_natoms()}))
"""


def lammps_commands(params, state, dt: float, steps: int, record_every: int, workdir: str) -> list[str]:
    """The LAMMPS input (one list of commands) for the strip system and ``state``; writes the data file."""
    from sphere_md.params import wall_damping

    radius, lat = float(params.radius), float(params.latitude)
    length, half_width = 2 * math.pi * radius, radius * lat
    x, v = embedded(state, params)
    n = x.shape[0]
    data, dump = os.path.join(workdir, "strip.data"), os.path.join(workdir, "strip.dump")
    ylo = -half_width - 1.0 - 2 * float(params.drive_amplitude)  # below the lowest wall
    with open(data, "w") as f:
        f.write(f"sphere_md cross-check strip\n\n{n} atoms\n1 atom types\n\n0.0 {length!r} xlo xhi\n"
                f"{ylo!r} {half_width + 1.0!r} ylo yhi\n-0.5 0.5 zlo zhi\n\nAtoms # sphere\n\n")
        for i in range(n):  # diameter 1, density 1 (the mass is set to 1 below), repr: exact round trip
            f.write(f"{i + 1} 1 1.0 1.0 {float(x[i, 0])!r} {float(x[i, 1])!r} 0.0\n")
        f.write("\nVelocities\n\n")
        for i in range(n):
            f.write(f"{i + 1} {float(v[i, 0])!r} {float(v[i, 1])!r} 0.0 0.0 0.0 0.0\n")
    k_n = float(params.k_n)
    g_n, g_s, mu = 2 * float(params.gamma_n), 2 * float(params.gamma_s), float(params.mu)  # m_eff = m / 2
    g_w = float(wall_damping(params))                                                    # m_eff = m
    clamp = " limit_damping" if params.clamp_normal else ""   # current LAMMPS clamps F_n only when asked
    wall = f"wall/gran hooke {k_n!r} 0.0 {g_w!r} 0.0 0.0 0{clamp} yplane"
    amplitude, frequency = float(params.drive_amplitude), float(params.drive_frequency)
    if amplitude > 0:
        # wiggle: y = lo + A - A cos(2 pi f tau), tau since the fix; sphere_md's bottom wall y = -R L - A sin(2 pi f t)
        # is that with lo = -R L - A at t = tau + 1 / (4 f) (run_sphere_md starts there).
        walls = [f"fix bottom all {wall} {-half_width - amplitude!r} NULL wiggle y {amplitude!r} {1.0 / frequency!r}",
                 f"fix top all {wall} NULL {half_width!r}"]
    else:
        walls = [f"fix walls all {wall} {-half_width!r} {half_width!r}"]
    return [
        "units lj", "dimension 2", "atom_style sphere", "boundary p f p", "comm_modify vel yes",
        f"read_data {data}", "set type 1 mass 1.0",
        f"pair_style gran/hooke {k_n!r} 0.0 {g_n!r} {g_s!r} {mu!r} 1{clamp}", "pair_coeff * *",
        "neighbor 0.3 bin", "neigh_modify delay 0 every 1 check yes",
        "fix integrate all nve",
        f"fix gravity all gravity {float(params.gravity)!r} vector 0 -1 0",
        *walls,
        "fix flat all enforce2d", f"timestep {dt!r}", "thermo 0",
        f"dump snap all custom {record_every} {dump} id mass x y vx vy",
        "dump_modify snap sort id format float %.17g",
        f"run {steps}",
    ]


def read_dump(path: str) -> dict:
    """A LAMMPS custom dump (id mass x y vx vy) -> {'step' (F,), 'mass', 'x', 'v' (F, N, 2)}."""
    steps, frames = [], []
    with open(path) as f:
        lines = f.read().split("\n")
    i = 0
    while i < len(lines) and lines[i].startswith("ITEM: TIMESTEP"):
        steps.append(int(lines[i + 1]))
        n = int(lines[i + 3])
        frames.append(np.array([row.split() for row in lines[i + 9:i + 9 + n]], dtype=np.float64))
        i += 9 + n
    rows = np.stack(frames)
    return dict(step=np.array(steps), mass=rows[..., 1], x=rows[..., 2:4], v=rows[..., 4:6])


def run_lammps(params, state, dt: float, steps: int, record_every: int, python: str = DEFAULT_LAMMPS_PYTHON) -> dict:
    """LAMMPS gran/hooke on the strip from ``state``: {'time', 'ke', 'x', 'v', 'version', 'wall_s'}."""
    env, why = lammps_env(python)
    if env is None:
        raise LammpsUnavailable(why)
    with tempfile.TemporaryDirectory(prefix="lammps_crosscheck_") as work:
        commands = json.dumps(lammps_commands(params, state, dt, steps, record_every, work))
        t0 = time.perf_counter()
        proc = subprocess.run([python, "-c", _CHILD], input=commands, env=env, capture_output=True, text=True,
                              timeout=7200)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"LAMMPS failed (rc {proc.returncode}): {proc.stderr.strip()[-800:]}")
        info = json.loads(proc.stdout.strip().splitlines()[-1])
        out = read_dump(os.path.join(work, "strip.dump"))
    if not np.all(out["mass"] == 1.0):
        raise RuntimeError("LAMMPS masses are not 1")
    ke = 0.5 * np.sum(out["mass"] * np.sum(out["v"] ** 2, -1), -1)
    return dict(time=out["step"] * dt, ke=ke, x=out["x"], v=out["v"], version=info["version"], wall_s=wall)


# --- comparisons ---------------------------------------------------------------------------------------

def position_difference(xa, xb, period: float):
    """|x_a - x_b| per disk [d], minimum image along the periodic x."""
    d = np.array(xa) - np.asarray(xb)
    d[..., 0] -= period * np.round(d[..., 0] / period)
    return np.sqrt(np.sum(d * d, -1))


def compare(a: dict, b: dict, period: float) -> dict:
    """Max relative KE difference over the common records, and the position differences (max, final) [d]."""
    if not np.allclose(a["time"], b["time"], rtol=0, atol=1e-9):
        raise ValueError("the two runs recorded at different times")
    rel = np.abs(a["ke"] - b["ke"]) / np.abs(b["ke"])
    out = dict(max_rel_ke=float(np.max(rel)), rel_ke=rel.tolist(), ke_final=float(b["ke"][-1]))
    if "x" in a and "x" in b:
        dx = position_difference(a["x"], b["x"], period)
        out.update(max_pos=float(np.max(dx)), final_pos=float(np.max(dx[-1])),
                   final_pos_rel_strip=float(np.max(dx[-1]) / period))
    return out


def contacts_of(x, period: float, diameter: float = 1.0):
    """Number of touching pairs (centre distance < d, minimum image along x) in each frame of x (..., N, 2)."""
    x = np.asarray(x)
    frames = x.reshape(-1, *x.shape[-2:])
    counts = np.empty(len(frames), np.int64)
    upper = np.triu(np.ones(x.shape[-2:-1] * 2, bool), 1)
    for k, frame in enumerate(frames):
        d = frame[:, None, :] - frame[None, :, :]
        d[..., 0] -= period * np.round(d[..., 0] / period)
        counts[k] = np.count_nonzero((np.sum(d * d, -1) < diameter**2) & upper)
    return counts.reshape(x.shape[:-2])


def horizon(time_s, rel, level: float):
    """First record time at which the relative KE difference exceeds ``level`` (None: never)."""
    above = np.nonzero(rel > level)[0]
    return float(time_s[above[0]]) if above.size else None


def paired_test(a, b):
    """Paired t statistic of the per-seed differences a_s - b_s: (mean, standard error, t, two-sided p)."""
    from scipy import stats

    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    se = float(np.std(d, ddof=1) / math.sqrt(d.size))
    t = float(np.mean(d) / se) if se > 0 else (0.0 if np.all(d == 0) else math.inf)
    return float(np.mean(d)), se, t, float(2 * stats.t.sf(abs(t), d.size - 1))


# --- the experiment ------------------------------------------------------------------------------------

OBSERVABLES = {"kinetic_energy": "KE", "n_contacts": "contacts", "mean_height": "<y>"}


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="output folder (created if missing)")
    p.add_argument("--lammps-python", default=DEFAULT_LAMMPS_PYTHON,
                   help=f"interpreter with the lammps and mpich wheels (default {DEFAULT_LAMMPS_PYTHON})")
    p.add_argument("--n", type=int, default=100, help="disks (default 100)")
    p.add_argument("--radius", type=float, default=4.0, help="R: strip length 2 pi R (default 4: area fraction 0.50)")
    p.add_argument("--latitude", type=float, default=45.0, help="L in degrees: half width R L (default 45)")
    p.add_argument("--dt", type=float, default=1e-4)
    p.add_argument("--exact-time", type=float, default=0.5)
    p.add_argument("--record", type=float, default=0.01, help="time between records (default 0.01)")
    p.add_argument("--tolerance", type=float, default=1e-6)
    p.add_argument("--seeds", default="0-31", help="seeds, as a-b or a,b,c (default 0-31)")
    p.add_argument("--drive-amplitude", type=float, default=0.25, help="part 3's bottom wall amplitude A [d]")
    p.add_argument("--drive-frequency", type=float, default=2.0, help="part 3's bottom wall frequency f")
    p.add_argument("--stat-time", type=float, default=30.0, help="length of part 3's runs (default 30)")
    p.add_argument("--stat-from", type=float, default=10.0, help="start of part 3's averages (default 10)")
    p.add_argument("--controls", default="gamma-not-doubled",
                   help="part 3's controls, comma-separated: gamma-not-doubled, clamped (default gamma-not-doubled)")
    p.add_argument("--no-control", action="store_true", help="part 3 without controls")
    p.add_argument("--no-convergence", action="store_true", help="skip part 2")
    p.add_argument("--no-statistics", action="store_true", help="skip part 3")
    p.add_argument("--quick", action="store_true", help="4 seeds of 14 time units, statistics from t = 8")
    args = p.parse_args(argv)
    if args.quick:
        args.seeds, args.stat_time, args.stat_from = "0-3", 14.0, 8.0
    if "-" in args.seeds:
        lo, hi = (int(x) for x in args.seeds.split("-"))
        args.seeds = list(range(lo, hi + 1))
    else:
        args.seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    args.controls = [] if args.no_control else [c.strip() for c in args.controls.split(",") if c.strip()]
    unknown = set(args.controls) - {"gamma-not-doubled", "clamped"}
    if unknown:
        p.error(f"unknown control(s) {sorted(unknown)}")
    return args


def steps_of(duration: float, dt: float, record: float):
    """(steps, record_every) for ``duration`` at ``dt`` with a record every ``record`` time units."""
    every = max(1, int(round(record / dt)))
    return int(round(duration / dt / every)) * every, every


def part_exact(args, params, state, label, log):
    steps, every = steps_of(args.exact_time, args.dt, args.record)
    lmp = run_lammps(params, state, args.dt, steps, every, args.lammps_python)
    smd = run_sphere_md(params, state, args.dt, steps, every, "verlet-half")
    cmp = compare(smd, lmp, 2 * math.pi * float(params.radius))
    lmp_contacts = contacts_of(lmp["x"], 2 * math.pi * float(params.radius))
    cmp.update(model=label, dt=args.dt, steps=steps, duration=steps * args.dt, lammps_version=lmp["version"],
               ke_initial=float(lmp["ke"][0]), mean_contacts=float(np.mean(smd["contacts"])),
               max_contacts=int(np.max(smd["contacts"])), contacts_differ=int(np.sum(lmp_contacts != smd["contacts"])),
               time=lmp["time"].tolist(), ke_lammps=lmp["ke"].tolist(), ke_sphere_md=smd["ke"].tolist(),
               lammps_wall_s=lmp["wall_s"], sphere_md_wall_s=smd["wall_s"],
               passed=bool(cmp["max_rel_ke"] < args.tolerance and cmp["max_pos"] < args.tolerance))
    log(f"part 1, {label}: verlet-half vs LAMMPS {lmp['version']}, dt {args.dt:g}, {steps * args.dt:g} time units, "
        f"KE {cmp['ke_initial']:.4g} -> {cmp['ke_final']:.4g}, disk-disk contacts {cmp['mean_contacts']:.1f} on "
        f"average (max {cmp['max_contacts']}; records where the counts differ: {cmp['contacts_differ']}): "
        f"max |dKE|/KE = {cmp['max_rel_ke']:.2e}, max |dx| = {cmp['max_pos']:.2e} d (final {cmp['final_pos']:.2e} d "
        f"= {cmp['final_pos_rel_strip']:.1e} of the strip length): {'PASS' if cmp['passed'] else 'FAIL'} "
        f"(tolerance {args.tolerance:g})")
    return cmp


def part_convergence(args, params, state, log):
    period = 2 * math.pi * float(params.radius)
    rows, previous = [], None
    for factor in (2.0, 1.0, 0.5, 0.25):
        dt = args.dt * factor
        steps, every = steps_of(args.exact_time, dt, args.record)
        lmp = run_lammps(params, state, dt, steps, every, args.lammps_python)
        row, runs = dict(dt=dt), dict(lammps=lmp)
        for name in ("verlet", "verlet-half"):
            runs[name] = run_sphere_md(params, state, dt, steps, every, name)
            c = compare(runs[name], lmp, period)
            row[name] = dict(max_rel_ke=c["max_rel_ke"], max_pos=c["max_pos"])
        if previous is not None:  # self-convergence: each code against itself at twice this dt
            for name in runs:
                c = compare(previous[name], runs[name], period)
                row[f"{name} vs itself at 2 dt"] = dict(max_rel_ke=c["max_rel_ke"], max_pos=c["max_pos"])
        rows.append(row)
        previous = runs
        same, half = row["verlet"], row["verlet-half"]
        log(f"part 2, dt {dt:.3g}: verlet vs LAMMPS (same dt) max |dKE|/KE = {same['max_rel_ke']:.2e}, max |dx| = "
            f"{same['max_pos']:.2e} d; verlet-half vs LAMMPS: {half['max_rel_ke']:.2e}, {half['max_pos']:.2e} d"
            + "".join(f"; {k}: {v['max_rel_ke']:.2e}, {v['max_pos']:.2e} d" for k, v in row.items() if "itself" in k))
    dts = np.log([r["dt"] for r in rows])
    order_ke = float(np.polyfit(dts, np.log([r["verlet"]["max_rel_ke"] for r in rows]), 1)[0])
    order_x = float(np.polyfit(dts, np.log([r["verlet"]["max_pos"] for r in rows]), 1)[0])
    log(f"part 2: fitted order in dt of the verlet - LAMMPS (same dt) difference: KE {order_ke:.2f}, "
        f"positions {order_x:.2f}")
    return dict(rows=rows, order_ke=order_ke, order_pos=order_x)


def window_means(run: dict, period: float, t_from: float) -> dict:
    """Per member (leading axis) time averages over t >= t_from of KE, contacts and the mean disk height."""
    sel = run["time"] >= t_from - 1e-9
    x = np.asarray(run["x"])[..., sel, :, :]
    contacts = run["contacts"][..., sel] if "contacts" in run else contacts_of(x, period)
    return dict(kinetic_energy=np.mean(run["ke"][..., sel], -1), n_contacts=np.mean(contacts, -1),
                mean_height=np.mean(x[..., 1], (-1, -2)))


def part_statistics(args, base, log):
    steps, every = steps_of(args.stat_time, args.dt, args.record)
    period = 2 * math.pi * float(base.radius)
    states = [initial_state(base, args.n, seed) for seed in args.seeds]
    lmp_means, lmp_ke, lmp_time = [], [], None
    for state in states:
        lmp = run_lammps(base, state, args.dt, steps, every, args.lammps_python)
        lmp_means.append(window_means(lmp, period, args.stat_from))
        lmp_ke.append(lmp["ke"])
        lmp_time = lmp["time"]
    lammps = {k: np.array([m[k] for m in lmp_means]) for k in OBSERVABLES}
    lmp_ke = np.array(lmp_ke)
    variants = {"verlet-half": (base, "verlet-half"), "verlet": (base, "verlet")}
    if "gamma-not-doubled" in args.controls:
        variants["control: gamma not doubled"] = (base.replace(gamma_n=base.gamma_n / 2, gamma_s=base.gamma_s / 2),
                                                  "verlet")
    if "clamped" in args.controls:
        variants["control: clamped"] = (base.replace(clamp_normal=not base.clamp_normal), "verlet")
    out = dict(seeds=args.seeds, dt=args.dt, duration=steps * args.dt, average_from=args.stat_from,
               drive_amplitude=float(base.drive_amplitude), drive_frequency=float(base.drive_frequency),
               lammps={k: v.tolist() for k, v in lammps.items()}, variants={})
    for name, (params, integ) in variants.items():
        run = run_sphere_md_members(params, states, args.dt, steps, every, integ)
        means = window_means(run, period, args.stat_from)
        rel = np.abs(run["ke"] - lmp_ke) / lmp_ke
        horizons = {f"{lv:g}": [horizon(lmp_time, r, lv) for r in rel] for lv in (1e-6, 1e-2)}
        entry = dict(values={k: v.tolist() for k, v in means.items()}, horizons=horizons, wall_s=run["wall_s"],
                     max_rel_ke_before_stat_from=float(np.max(rel[:, lmp_time < args.stat_from])), tests={})
        log(f"part 3, {name} ({run['wall_s']:.0f} s for {len(states)} members): first time |dKE|/KE > 1e-6 per seed "
            f"{horizons['1e-06']}, > 1e-2 {horizons['0.01']}")
        for key, short in OBSERVABLES.items():
            mean, se, t, p = paired_test(means[key], lammps[key])
            sem = lambda v: float(np.std(v, ddof=1) / math.sqrt(len(v)))  # noqa: E731
            entry["tests"][key] = dict(lammps_mean=float(np.mean(lammps[key])), lammps_sem=sem(lammps[key]),
                                       mean=float(np.mean(means[key])), sem=sem(means[key]), mean_diff=mean,
                                       se_diff=se, t=t, p=p, passed=bool(abs(t) < 3))
            r = entry["tests"][key]
            log(f"part 3, {name}, {short} averaged over [{args.stat_from:g}, {steps * args.dt:g}): LAMMPS "
                f"{r['lammps_mean']:.4g} +- {r['lammps_sem']:.2g}, sphere_md {r['mean']:.4g} +- {r['sem']:.2g}; paired "
                f"difference {mean:+.3g} +- {se:.2g} (t = {t:+.2f}, p = {p:.2g}): {'agree' if abs(t) < 3 else 'DIFFER'}")
        entry["passed"] = all(r["passed"] for r in entry["tests"].values())
        out["variants"][name] = entry
    return out


def machine():
    import jax

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return dict(platform=platform.platform(), cpu=cpu, cpus=os.cpu_count(), python=sys.version.split()[0],
                jax=jax.__version__, backend=jax.default_backend())


def main(argv=None):
    args = parse(argv)
    os.makedirs(args.out, exist_ok=True)
    lines = []

    def log(msg):
        print(msg, flush=True)
        lines.append(msg)

    from sphere_md.initial import area_fraction
    from sphere_md.params import wall_damping

    paper = strip_params(args.radius, args.latitude, clamp_normal=False)
    clamped = paper.replace(clamp_normal=True)
    driven = paper.replace(drive_amplitude=args.drive_amplitude, drive_frequency=args.drive_frequency)
    state = initial_state(paper, args.n, args.seeds[0])
    log(f"strip: N = {args.n}, R = {args.radius:g} (length {2 * math.pi * args.radius:.4f} d), half width "
        f"{float(paper.radius * paper.latitude):.4f} d, area fraction {area_fraction(paper, args.n):.3f}; "
        f"K_n {float(paper.k_n):g}, gamma_n {float(paper.gamma_n):g}, gamma_s {float(paper.gamma_s):g}, "
        f"mu {float(paper.mu):g}, wall restitution {float(paper.wall_restitution):g} (gamma_w "
        f"{float(wall_damping(paper)):.6g} unclamped, {float(wall_damping(clamped)):.6g} clamped); driven wall "
        f"A = {args.drive_amplitude:g} d, f = {args.drive_frequency:g}")
    report = dict(command=" ".join(["python"] + sys.argv), machine=machine(), n=args.n, radius=args.radius,
                  latitude=args.latitude, area_fraction=area_fraction(paper, args.n), seeds=args.seeds)
    t0 = time.perf_counter()
    report["exact"] = [part_exact(args, paper, state, "paper model (unclamped)", log),
                       part_exact(args, clamped, state, "clamped (LAMMPS limit_damping)", log),
                       part_exact(args, driven, state, "paper model, driven bottom wall (LAMMPS wiggle)", log)]
    if not args.no_convergence:
        report["convergence"] = part_convergence(args, paper, state, log)
    if not args.no_statistics:
        report["statistics"] = part_statistics(args, driven, log)
    report["wall_s"] = time.perf_counter() - t0
    log(f"total wall time {report['wall_s']:.0f} s on {report['machine']['cpu']} ({report['machine']['cpus']} cpus)")
    with open(os.path.join(args.out, "lammps_crosscheck.json"), "w") as f:
        json.dump(report, f, indent=1)
    with open(os.path.join(args.out, "summary.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")
    return report


if __name__ == "__main__":
    main()
