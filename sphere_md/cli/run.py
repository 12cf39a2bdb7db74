"""``sphere-md run``: one simulation, written to a netCDF file (contract.md).

The run goes in chunks; after each the file is rewritten atomically with status "running" and an exact
checkpoint (:mod:`sphere_md.checkpoint`), so ``sphere-md run --resume FILE`` continues a killed run and
gives the same file contents as an uninterrupted run (same machine and precision).  SIGINT/SIGTERM stop the
run at the next chunk boundary with status "interrupted" (a second signal stops at once; the last
"running" checkpoint is then kept).  The helpers for progress, signals and resume options are shared with
``sphere-md sweep``.
"""

from __future__ import annotations

import math
import os
import sys
import time

from sphere_md import checkpoint as ckpt
from sphere_md import series as series_table
from sphere_md._version import __version__
from sphere_md.cli.interrupts import Interrupt, Stop, progress_bar  # noqa: F401  (re-exported)
from sphere_md.cli.options import (
    MODEL_DEFAULTS,
    _int,
    add_model_options,
    add_run_options,
    bidisperse_diameters_for,
    format_bidisperse,
    params_from_args,
    parse_bidisperse,
    resolve_latitude,
    run_attrs,
    surface_of_args,
)
from sphere_md.compile_cache import compile_time
from sphere_md.initial import FORCED_AREA_FRACTION, MAX_AREA_FRACTION, random_state
from sphere_md.integrators import available
from sphere_md.io import (
    MEASURED_ATTRS,
    FileFormatError,
    latitude_of_attrs,
    open_sphere_md,
    read_final_state,
    static_params_from_attrs,
    to_xarray,
    write_netcdf,
)
from sphere_md.params import LEAF_NAMES
from sphere_md.records import records_done
from sphere_md.simulation import checkpoint_template, recorded_series, resolve_pairs, simulate, spring_slots_of
from sphere_md.state import State
from sphere_md.validation import (
    InputError,
    check_int,
    check_packing,
    check_time_step,
    validate_all,
    validate_params,
    validate_run_options,
)


def add_parser(sub):
    p = sub.add_parser("run", help="run one simulation and write RUN.nc",
                       description="Run one simulation of disks on the sphere band and write a netCDF file. "
                                   "Exit status: 0 done, 2 bad input, 3 stopped by a guard (file kept, "
                                   "status 'failed: ...'), 130 interrupted (file kept, status 'interrupted', "
                                   "continue with --resume).")
    p.add_argument("--out", default=None,
                   help="output netCDF file (written atomically); required unless --resume, which defaults to "
                        "rewriting the resumed file")
    p.add_argument("--init", default=None,
                   help="start from the final state of a file this tool wrote (disks and geometry from the file)")
    p.add_argument("--trajectory", action="store_true", help="also store positions and velocities at every record "
                   "(trajectory_theta, trajectory_phi, trajectory_v_theta, trajectory_v_phi)")
    add_checkpoint_options(p)
    add_model_options(p, bidisperse=True)
    add_run_options(p)
    p.set_defaults(func=run_command, parser=p)
    return p


def add_checkpoint_options(p):
    p.add_argument("--resume", default=None, metavar="FILE",
                   help="continue the run checkpointed in FILE (status 'running' or 'interrupted'); every option "
                        "comes from the file, an option given here must agree with it")
    p.add_argument("--checkpoint-every", type=_int, default=None, metavar="STEPS",
                   help="steps between checkpoints, rounded to whole records (default: 1/20 of the run, at most "
                        f"20000, and at most one checkpoint every {CHECKPOINT_MIN_INTERVAL_S:g} s of wall time)")


def check_output_path(path: str, option: str = "--out", example: str = "run.nc"):
    """An output file name whose folder exists and is writable (``option`` names it in the message)."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"{option} {path!r}: folder {folder!r} does not exist")
    if not os.access(folder, os.W_OK):
        raise InputError(f"{option} {path!r}: folder {folder!r} is not writable")
    if os.path.isdir(path):
        raise InputError(f"{option} {path!r} is a folder; give a file name such as {example}")


def default_checkpoint_every(steps: int, record_every: int) -> int:
    """About 1/20 of the run in whole records, at most 20000 steps, at least one record."""
    return max(record_every, min(20000, (steps // 20) // record_every * record_every or record_every))


# Without --checkpoint-every, a checkpoint is written no more often than this [wall-clock s]: a short run writes its
# file once, at the end (the default run, N = 100 for 10 000 steps, wrote it at each of its 20 chunks: 1.9 s of an
# 11 s warm start), and a killed run loses at most this much work plus one chunk.  --checkpoint-every STEPS writes
# at every STEPS, as asked.
CHECKPOINT_MIN_INTERVAL_S = 10.0


def checkpoint_due(explicit: bool):
    """``due()``: whether a chunk's checkpoint is written now (every chunk if ``explicit``, else when
    CHECKPOINT_MIN_INTERVAL_S have passed since the last write or the start)."""
    last = [time.perf_counter()]

    def due() -> bool:
        now = time.perf_counter()
        if explicit or now - last[0] >= CHECKPOINT_MIN_INTERVAL_S:
            last[0] = now
            return True
        return False

    return due


def geometry_from_init(args):
    """(State, radius, latitude_deg) from --init, refusing geometry options that contradict the file."""

    state, attrs = read_final_state(args.init)
    radius, latitude = float(attrs["radius"]), math.degrees(latitude_of_attrs(attrs))
    if args.radius is not None and not math.isclose(args.radius, radius, rel_tol=1e-12):
        raise InputError(f"--radius {args.radius:g} contradicts the --init file's radius {radius:g}; drop --radius")
    lat_given = resolve_latitude(args, radius) if (args.latitude is not None or args.band_width is not None) else None
    if lat_given is not None and not math.isclose(lat_given, latitude, rel_tol=1e-9):
        raise InputError(f"latitude {lat_given:g} deg contradicts the --init file's latitude {latitude:g} deg")
    if args.n is not None and args.n != state.n:
        raise InputError(f"--n {args.n} contradicts the --init file's {state.n} disks; drop --n")
    surface, given = static_params_from_attrs(attrs).surface_name, surface_of_args(args)
    if surface != given:
        raise InputError(f"--init file is on the surface {surface!r}, the options give {given!r}: give "
                         f"--surface {surface} (or --flat for the strip) exactly as the file was written")
    return state, radius, latitude


def _same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return str(a) == str(b)
    if isinstance(a, list | tuple) or isinstance(b, list | tuple):
        a, b = list(a), list(b)
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)


def check_resume_options(args, file_values: dict, where: str):
    """Refuse options given with --resume that contradict the file ({dest: value in the file}).

    An option counts as given when its value differs from the parser's default (argparse keeps no record
    of what was typed); options absent from ``file_values`` are ignored.
    """
    parser = args.parser
    for dest, file_value in file_values.items():
        value = getattr(args, dest, None)
        if value is None or value == parser.get_default(dest):
            continue
        if isinstance(value, bool):
            value = int(value)
        if file_value is None or not _same(value, file_value):
            option = "--" + dest.replace("_", "-")
            shown = "absent" if file_value is None else file_value
            raise InputError(f"{option} {value} contradicts {where}, which has {shown}; with --resume every option "
                             "comes from the file: drop it, or start a new run")


def enable_x64_for(attrs):
    """Match jax's precision to a file's (x64 = 1 turns double precision on before any array is made)."""
    import jax

    if int(attrs.get("x64", 0)) and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)


def check_version(attrs, where: str):
    """A checkpoint resumes bit for bit only with the sphere_md version that wrote it."""

    written = attrs.get("sphere_md_version")
    if written != __version__:
        raise FileFormatError(f"{where} was written by sphere_md {written}, this is {__version__}; resume it with "
                              f"sphere_md {written}")


# ------------------------------------------------------------------------------------------------ the command
RUN_RESUME_OPTIONS = ("radius", "n", "latitude", "band_width", "k_n", "gamma_n", "gamma_s", "mu", "wall_restitution",
                      "gravity", "drive_amplitude", "drive_frequency", "flat", "surface", "integrator", "clamp_normal",
                      "contact_law", "ablation", "zero_momentum", "steps", "dt", "record_every", "seed", "speed",
                      "x64", "trajectory", "checkpoint_every", "pairs", "bidisperse")


def _new_run(args):
    """(params, state, attrs, run settings) of a fresh run from the options."""
    import jax.numpy as jnp
    import numpy as np

    if args.out is None:
        raise InputError("--out is required (the output file, e.g. --out run.nc), unless --resume is given")
    check_output_path(args.out)
    if args.integrator not in available():
        raise InputError(f"--integrator must be one of {', '.join(available())}, got {args.integrator!r}")
    bidisperse = None if args.bidisperse is None else parse_bidisperse(args.bidisperse)
    if bidisperse is not None and args.init:
        raise InputError("--bidisperse cannot be combined with --init: the disks, their diameters included, come "
                         "from the --init file; drop --bidisperse")
    dtype = jnp.float64 if args.x64 else jnp.float32
    if args.init:
        state, radius, latitude = geometry_from_init(args)
        state = state.__class__(*(x.astype(dtype) if x.dtype.kind == "f" else x for x in
                                  (state.theta, state.phi, state.v_theta, state.v_phi, state.active,
                                   state.diameter, state.mass)))
        n = state.n
    else:
        radius = MODEL_DEFAULTS["radius"] if args.radius is None else args.radius
        latitude = resolve_latitude(args, radius)
        n = MODEL_DEFAULTS["n"] if args.n is None else args.n
        state = None
    params = validate_params(params_from_args(args, radius, latitude))
    diameters = masses = None
    if bidisperse is not None:
        check_int("--n", n, 1)
        diameters = bidisperse_diameters_for(bidisperse, n, args.seed)
        masses = diameters**2
    elif state is not None and not (np.all(np.asarray(state.diameter) == 1) and np.all(np.asarray(state.mass) == 1)):
        diameters, masses = np.asarray(state.diameter, np.float64), np.asarray(state.mass, np.float64)
    if diameters is None:
        steps, dt, record_every = validate_all(params, n=n, steps=args.steps, dt=args.dt,
                                               record_every=args.record_every, speed=args.speed, force=args.force)
    else:  # validate_all with the actual masses (contact time) and diameters (area fraction)
        steps, dt, record_every = validate_run_options(args.steps, args.dt, args.record_every, n, args.speed)
        check_time_step(params, dt, args.force, mass=masses)
        check_packing(params, n, args.force, diameter=diameters)
    every = default_checkpoint_every(steps, record_every) if args.checkpoint_every is None else \
        check_int("--checkpoint-every", args.checkpoint_every, 1)
    if state is None:
        state = random_state(params, n, seed=args.seed, speed=args.speed, zero_momentum=args.zero_momentum,
                             diameter=1.0 if diameters is None else diameters, dtype=dtype,
                             max_area_fraction=FORCED_AREA_FRACTION if args.force else MAX_AREA_FRACTION)
    attrs = run_attrs(args)
    attrs["bidisperse"] = format_bidisperse(bidisperse)
    attrs["pairs"] = resolve_pairs(args.pairs, n, params.spin)  # the choice made, so that a resumed run makes the same
    # a surface without parallels has no latitude nor band width (contract.md: "none")
    walls = params.surface.walls
    attrs.update(kind="run", n=n, latitude=latitude if walls else "none", init=args.init or "none",
                 trajectory=int(args.trajectory), band_width=2 * radius * math.radians(latitude) if walls else "none",
                 checkpoint_every=every)
    run = dict(steps=steps, dt=dt, record_every=record_every, integrator=args.integrator, trajectory=args.trajectory,
               chunk_steps=every, pairs=attrs["pairs"])
    return params, state, attrs, run, None, None, args.out


def _resumed_run(args):
    """(params, state, attrs, run settings, carry, previous series, out) from a --resume file."""
    import numpy as np

    where = f"--resume file {args.resume!r}"
    if args.init:
        raise InputError("--init cannot be combined with --resume (the resumed run's state comes from its file)")
    ds = open_sphere_md(args.resume)
    ckpt.check_resumable(ds, "run", where)
    check_version(ds.attrs, where)
    a = ds.attrs
    missing = [k for k in ("steps", "dt", "record_every", "integrator", "x64", "checkpoint_every", "trajectory",
                           "flat", "clamp_normal", "contact_law", "ablation") if k not in a]
    if missing:
        raise FileFormatError(f"{where} lacks the attributes {', '.join(missing)}; it cannot be resumed")
    if args.bidisperse is not None:  # compare as the file stores it
        args.bidisperse = format_bidisperse(parse_bidisperse(args.bidisperse))
    check_resume_options(args, {k: a.get(k, "none" if k == "bidisperse" else None) for k in RUN_RESUME_OPTIONS},
                         where)
    out = args.out or args.resume
    check_output_path(out)
    enable_x64_for(a)
    dtype = np.dtype(np.float64 if int(a["x64"]) else np.float32)
    static = static_params_from_attrs(a)
    params = ckpt.from_variables(ds, static.replace(**{k: np.zeros((), np.float64) for k in LEAF_NAMES}), "params",
                                 where, host_values=True)
    try:
        fields = [ds[f].values for f in ("theta", "phi", "v_theta", "v_phi")]
        state = State(*(x.astype(dtype) for x in fields), ds["active"].values.astype(bool),
                      ds["diameter"].values.astype(dtype), ds["mass"].values.astype(dtype))
    except KeyError as exc:
        raise FileFormatError(f"{where} lacks the final-state variable {exc}; it cannot be resumed") from None
    integrator = str(a["integrator"])
    # with spin the springs' history has the length of the list's pairs at the checkpoint (its capacities)
    template = checkpoint_template(state, params.astype(dtype), integrator, spring_slots_of(ds))
    carry = ckpt.from_variables(ds, template, "carry", where)
    names = recorded_series(static, bool(int(a["trajectory"])))
    previous = {"time": ds.time.values}
    for name in names:
        var = series_table.variable_of(name)
        if var == "ablation_energy" and var not in ds and str(a.get("ablation", "none")) == "none":
            previous[name] = np.zeros(ds.time.shape, ds["kinetic_energy"].dtype)   # a file from before it existed
            continue
        if var not in ds:
            raise FileFormatError(f"{where} lacks the series {var}; it cannot be resumed")
        previous[name] = ds[var].values
    if len(previous["time"]) - 1 != records_done(int(carry.step), int(a["record_every"])):
        raise FileFormatError(f"{where}: its series ({len(previous['time'])} records) do not match its checkpoint "
                              f"(step {int(carry.step)})")
    attrs = {k: v for k, v in a.items() if not ckpt.is_checkpoint_attr(k) and k not in MEASURED_ATTRS}
    run = dict(steps=int(a["steps"]), dt=float(a["dt"]), record_every=int(a["record_every"]), integrator=integrator,
               trajectory=bool(int(a["trajectory"])), chunk_steps=int(a["checkpoint_every"]),
               pairs=str(a.get("pairs", "all")))
    return params, state, attrs, run, carry, previous, out


def run_command(args) -> int:
    if args.resume:
        params, state, attrs, run, carry, previous, out = _resumed_run(args)
    else:
        params, state, attrs, run, carry, previous, out = _new_run(args)
    steps = run["steps"]
    done = 0 if carry is None else int(carry.step)
    bar = progress_bar(args, steps, done)

    def checkpoint_dataset(partial):
        return ckpt.add_checkpoint(to_xarray(partial, attrs), {"carry": partial.carry, "params": partial.params})

    due = checkpoint_due(args.checkpoint_every is not None)
    with Interrupt() as interrupt:
        def on_chunk(partial):
            if due():
                write_netcdf(checkpoint_dataset(partial), out)
            if bar is not None:
                bar.update(int(partial.carry.step) - bar.n)
            if interrupt.signum is not None:
                raise Stop(partial)

        started = time.perf_counter()
        try:
            with compile_time() as compiled:
                result = simulate(params, state, callback=on_chunk, carry=carry, previous=previous, **run)
        except Stop as stop:
            partial = stop.args[0]
            partial.status = "interrupted"
            write_netcdf(checkpoint_dataset(partial), out)
            if bar is not None:
                bar.close()
            print(f"sphere-md: interrupted at step {int(partial.carry.step)} of {steps}; the records so far and a "
                  f"checkpoint are in {out} (status 'interrupted'); continue with: sphere-md run --resume {out}",
                  file=sys.stderr)
            return 130
        elapsed = time.perf_counter() - started
    if bar is not None:
        bar.update(steps - bar.n)
        bar.close()
    write_netcdf(to_xarray(result, {**attrs, "wall_time_s": elapsed, **compiled.as_attrs(elapsed)}), out)
    if result.fault:
        print(f"sphere-md: run {result.status}; records up to step {result.fault['step']} are kept in {out}",
              file=sys.stderr)
        return 3
    series = result.series
    print(f"wrote {out}: {attrs['n']} disks, R = {float(params.radius):g}, {steps} steps in {elapsed:.1f} s "
          f"({compiled.seconds:.1f} s compiling {compiled.programs} programs, {compiled.loaded} from the cache); "
          f"KE {series['kinetic_energy'][0]:.4g} -> {series['kinetic_energy'][-1]:.4g}, "
          f"dissipated {series['dissipated_energy'][-1]:.4g}")
    return 0
