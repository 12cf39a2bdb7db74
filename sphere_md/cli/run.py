"""``sphere-md run``: one simulation, written to a netCDF file (contract.md)."""

from __future__ import annotations

import math
import os
import signal
import sys
import time

from sphere_md.cli.options import (
    MODEL_DEFAULTS,
    add_model_options,
    add_run_options,
    params_from_args,
    resolve_latitude,
    run_attrs,
)
from sphere_md.validation import InputError


def add_parser(sub):
    p = sub.add_parser("run", help="run one simulation and write RUN.nc",
                       description="Run one simulation of disks on the sphere band and write a netCDF file. "
                                   "Exit status: 0 done, 2 bad input, 3 stopped by a guard (file kept, "
                                   "status 'failed: ...'), 130 interrupted.")
    p.add_argument("--out", required=True, help="output netCDF file (written atomically)")
    p.add_argument("--init", default=None,
                   help="start from the final state of a file this tool wrote (disks and geometry from the file)")
    p.add_argument("--trajectory", action="store_true", help="also store positions at every record")
    add_model_options(p)
    add_run_options(p)
    p.set_defaults(func=run_command)
    return p


def check_output_path(path: str):
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"--out {path!r}: folder {folder!r} does not exist")
    if not os.access(folder, os.W_OK):
        raise InputError(f"--out {path!r}: folder {folder!r} is not writable")
    if os.path.isdir(path):
        raise InputError(f"--out {path!r} is a folder; give a file name such as run.nc")


def geometry_from_init(args):
    """(State, radius, latitude_deg) from --init, refusing geometry options that contradict the file."""
    from sphere_md.io import read_final_state

    state, attrs = read_final_state(args.init)
    radius, latitude = float(attrs["radius"]), float(attrs["latitude"])
    if args.radius is not None and not math.isclose(args.radius, radius, rel_tol=1e-12):
        raise InputError(f"--radius {args.radius:g} contradicts the --init file's radius {radius:g}; drop --radius")
    lat_given = resolve_latitude(args, radius) if (args.latitude is not None or args.band_width is not None) else None
    if lat_given is not None and not math.isclose(lat_given, latitude, rel_tol=1e-9):
        raise InputError(f"latitude {lat_given:g} deg contradicts the --init file's latitude {latitude:g} deg")
    if args.n is not None and args.n != state.n:
        raise InputError(f"--n {args.n} contradicts the --init file's {state.n} disks; drop --n")
    if bool(int(attrs.get("flat", 0))) != bool(args.flat):
        raise InputError(f"--init file has flat = {attrs.get('flat')}: give --flat exactly when the file is a strip")
    return state, radius, latitude


class _Interrupt:
    """SIGINT/SIGTERM set a flag; the run stops at the next chunk boundary, after a checkpoint."""

    def __init__(self):
        self.signum = None

    def __enter__(self):
        self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _handle(self, signum, frame):
        self.signum = signum

    def __exit__(self, *exc):
        for s, handler in self._old.items():
            signal.signal(s, handler)


class _Stop(Exception):
    pass


def run_command(args) -> int:
    import jax.numpy as jnp

    from sphere_md.initial import MAX_AREA_FRACTION, random_state
    from sphere_md.integrators import available
    from sphere_md.io import to_xarray, write_netcdf
    from sphere_md.simulation import simulate
    from sphere_md.validation import validate_all, validate_params

    check_output_path(args.out)
    if args.integrator not in available():
        raise InputError(f"--integrator must be one of {', '.join(available())}, got {args.integrator!r}")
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
    steps, dt, record_every = validate_all(params, n=n, steps=args.steps, dt=args.dt,
                                           record_every=args.record_every, speed=args.speed, force=args.force)
    if state is None:
        state = random_state(params, n, seed=args.seed, speed=args.speed, zero_momentum=args.zero_momentum,
                             dtype=dtype, max_area_fraction=0.9 if args.force else MAX_AREA_FRACTION)

    attrs = run_attrs(args)
    attrs.update(n=n, latitude=latitude, init=args.init or "none", trajectory=int(args.trajectory),
                 band_width=2 * radius * math.radians(latitude))
    show_progress = sys.stderr.isatty() if args.progress is None else args.progress
    bar = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, unit="step", desc="sphere-md run", file=sys.stderr, dynamic_ncols=True)
    chunk_steps = max(record_every, min(20000, (steps // 20) // record_every * record_every or record_every))

    with _Interrupt() as interrupt:
        def checkpoint(partial):
            write_netcdf(to_xarray(partial, attrs), args.out)
            if bar is not None:
                bar.update(int(partial.carry.step) - bar.n)
            if interrupt.signum is not None:
                raise _Stop(partial)

        started = time.perf_counter()
        try:
            result = simulate(params, state, steps=steps, dt=dt, record_every=record_every,
                              integrator=args.integrator, trajectory=args.trajectory, chunk_steps=chunk_steps,
                              callback=checkpoint)
        except _Stop as stop:
            partial = stop.args[0]
            partial.status = "interrupted"
            write_netcdf(to_xarray(partial, attrs), args.out)
            if bar is not None:
                bar.close()
            print(f"sphere-md: interrupted at step {int(partial.carry.step)}; the records so far are in "
                  f"{args.out} (status 'interrupted')", file=sys.stderr)
            return 130
        elapsed = time.perf_counter() - started
    if bar is not None:
        bar.update(steps - bar.n)
        bar.close()
    write_netcdf(to_xarray(result, {**attrs, "wall_time_s": elapsed}), args.out)
    if result.fault:
        print(f"sphere-md: run {result.status}; records up to step {result.fault['step']} are kept in {args.out}",
              file=sys.stderr)
        return 3
    series = result.series
    print(f"wrote {args.out}: {n} disks, R = {radius:g}, {steps} steps in {elapsed:.1f} s; "
          f"KE {series['kinetic_energy'][0]:.4g} -> {series['kinetic_energy'][-1]:.4g}, "
          f"dissipated {series['dissipated_energy'][-1]:.4g}")
    return 0
