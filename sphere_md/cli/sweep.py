"""``sphere-md sweep``: a (radius, n, replica) grid simulated as one vmapped program (contract.md).

    sphere-md sweep --out SWEEP.nc --radii 5,10,20 --n 50,100,200 [--replicas K] [model options] [run options]

Replica r of ``--seed S`` starts from exactly the state ``sphere-md run --seed S+r`` draws at that radius and
n.  The file is rewritten atomically after every chunk (status "running", with an exact checkpoint);
``--resume FILE`` continues it; SIGINT/SIGTERM stop at the next chunk boundary (status "interrupted").
Exit status: 0 done, 2 bad input, 3 some member stopped by a guard (see ``member_status``), 130 interrupted.
"""

from __future__ import annotations

import math
import sys
import time

from sphere_md import checkpoint as ckpt
from sphere_md import ensembles, sweeps
from sphere_md.cli.options import (
    MODEL_DEFAULTS,
    _float,
    _int,
    add_model_options,
    add_run_options,
    format_bidisperse,
    params_from_args,
    parse_bidisperse,
)
from sphere_md.cli.run import (
    Interrupt,
    Stop,
    add_checkpoint_options,
    check_output_path,
    check_resume_options,
    check_version,
    checkpoint_due,
    default_checkpoint_every,
    enable_x64_for,
    progress_bar,
)
from sphere_md.compile_cache import compile_time
from sphere_md.integrators import available
from sphere_md.io import compressed_encoding, open_sphere_md, write_netcdf
from sphere_md.validation import InputError, check_int, check_range, validate_run_options


def add_parser(sub):
    p = sub.add_parser("sweep", help="simulate a grid of radii x disk counts x replicas as one program",
                       description="Simulate every (radius, n, replica) member of a grid as one vmapped program and "
                       "write a netCDF file (contract.md). Replica r of --seed S starts from the state 'sphere-md "
                       "run --seed S+r' draws. Exit status: 0 done, 2 bad input, 3 some member stopped by a guard "
                       "(see member_status), 130 interrupted (continue with --resume).")
    p.add_argument("--out", default=None,
                   help="output netCDF file (written atomically); required unless --resume, which defaults to "
                        "rewriting the resumed file")
    g = p.add_argument_group("grid")
    g.add_argument("--radii", default=None, help="comma-separated sphere radii in d, e.g. 5,10,20")
    g.add_argument("--n", default=None, help="comma-separated disk counts, e.g. 50,100,200 (padded to the largest)")
    g.add_argument("--replicas", type=_int, default=1,
                   help="members per (radius, n); replica r uses seed --seed + r (default 1)")
    g.add_argument("--latitude", type=_float, default=None,
                   help="the parallels sit at latitudes +DEG and -DEG, at every radius (default 45)")
    g.add_argument("--band-width", type=_float, default=None,
                   help="instead of --latitude: arc length W between the parallels in d, the same at every radius "
                        "(latitude = W / 2R per radius)")
    p.add_argument("--trajectory", action="store_true", help="also store positions and velocities at every record "
                   "(trajectory_theta, trajectory_phi, trajectory_v_theta, trajectory_v_phi)")
    d = p.add_argument_group("several hosts (docs/scaling.md)")
    d.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() first: one process per host, the members sharded over "
                        "every host's devices, process 0 writes the file; the cluster (SLURM, Open MPI, Kubernetes, "
                        "Cloud TPU) is detected, or give JAX_COORDINATOR_ADDRESS=host:port and the two options below")
    d.add_argument("--num-processes", type=_int, default=None, help="with --distributed: the number of processes")
    d.add_argument("--process-id", type=_int, default=None, help="with --distributed: this process's index")
    add_checkpoint_options(p)
    add_model_options(p, geometry=False, n=False, bidisperse=True)
    add_run_options(p)
    p.set_defaults(func=sweep_command, parser=p)
    return p


def parse_list(option: str, text, kind: str) -> list:
    """A comma-separated list of numbers ("5,10,20") as floats (kind "float") or ints (kind "int")."""
    example = "5,10,20" if kind == "float" else "50,100,200"
    if text is None or not str(text).strip():
        raise InputError(f"{option} needs a comma-separated list of {'numbers' if kind == 'float' else 'integers'} "
                         f"such as {example}, got {'nothing' if text is None else repr(text)}")
    items = [item.strip() for item in str(text).split(",")]
    values = []
    for item in items:
        if not item:
            raise InputError(f"{option} {text!r} has an empty entry; give a list such as {example}")
        try:
            value = float(item)
        except ValueError:
            raise InputError(f"{option} {text!r}: {item!r} is not a number; give a list such as {example}") from None
        if kind == "int":
            values.append(check_int(f"{option} entry", item if math.isfinite(value) else value, 1))
        else:
            values.append(check_range(f"{option} entry", value, 0.0, None, low_open=True))
    if len(set(values)) != len(values):
        raise InputError(f"{option} {text!r} repeats a value; give distinct values")
    return values


def _resume_values(ds) -> dict:
    """{option dest: the file's value} for the contradiction check of --resume."""
    a = ds.attrs
    values = {k: a.get(k) for k in ("k_n", "gamma_n", "gamma_s", "mu", "wall_restitution", "gravity", "drive_amplitude",
                                    "drive_frequency", "flat", "surface", "integrator", "clamp_normal", "contact_law",
                                    "ablation",
                                    "zero_momentum", "steps", "dt", "record_every", "seed", "speed", "x64",
                                    "trajectory", "checkpoint_every", "replicas", "pairs", "spin", "k_t",
                                    "wall_friction", "bidisperse")}
    values["latitude"] = a.get("latitude")
    values["band_width"] = a.get("band_width")
    return values


def _check_resume_grid(args, ds, where):
    """--radii / --n given with --resume must be the file's (as numbers)."""
    for option, dest, kind, coord in (("--radii", "radii", "float", "radius"), ("--n", "n", "int", "n")):
        text = getattr(args, dest)
        if text is None:
            continue
        given = parse_list(option, text, kind)
        stored = ds[coord].values.tolist()
        if len(given) != len(stored) or any(not math.isclose(x, y, rel_tol=1e-12) for x, y in
                                            zip(given, stored, strict=True)):
            raise InputError(f"{option} {text} contradicts {where}, which has {','.join(f'{v:g}' for v in stored)}; "
                             "with --resume every option comes from the file: drop it, or start a new sweep")


def sweep_command(args) -> int:
    import jax

    if args.distributed:
        jax.distributed.initialize(num_processes=args.num_processes, process_id=args.process_id)
    elif args.num_processes is not None or args.process_id is not None:
        raise InputError("--num-processes and --process-id need --distributed")
    writer = jax.process_index() == 0
    resume_ds = None
    if args.resume:
        where = f"--resume file {args.resume!r}"
        resume_ds = open_sphere_md(args.resume)

        ckpt.check_resumable(resume_ds, "sweep", where)
        check_version(resume_ds.attrs, where)
        _check_resume_grid(args, resume_ds, where)
        if args.bidisperse is not None:  # compare as the file stores it
            args.bidisperse = format_bidisperse(parse_bidisperse(args.bidisperse))
        check_resume_options(args, _resume_values(resume_ds), where)
        out = args.out or args.resume
        check_output_path(out)
        enable_x64_for(resume_ds.attrs)
        steps = int(resume_ds.attrs["steps"])
        done = min(steps, (resume_ds.sizes["time"] - 1) * int(resume_ds.attrs["record_every"]))
        shape = "x".join(str(resume_ds.sizes[d]) for d in ensembles.MEMBER_DIMS)
    else:
        if args.out is None:
            raise InputError("--out is required (the output file, e.g. --out sweep.nc), unless --resume is given")
        check_output_path(args.out)
        out = args.out
        radii = parse_list("--radii", args.radii, "float")
        ns = parse_list("--n", args.n, "int")
        replicas = check_int("--replicas", args.replicas, 1)
        if args.latitude is not None and args.band_width is not None:
            raise InputError("give either --latitude or --band-width, not both")
        if args.band_width is not None:
            check_range("--band-width", args.band_width, 0.0, None, low_open=True)

        if args.integrator not in available():
            raise InputError(f"--integrator must be one of {', '.join(available())}, got {args.integrator!r}")
        latitude = MODEL_DEFAULTS["latitude"] if args.latitude is None else args.latitude
        params = params_from_args(args, radii[0], latitude)
        steps, _, record_every = validate_run_options(args.steps, args.dt, args.record_every, speed=args.speed)
        bidisperse = None if args.bidisperse is None else parse_bidisperse(args.bidisperse)
        done = 0
        every = default_checkpoint_every(steps, record_every) if args.checkpoint_every is None else \
            check_int("--checkpoint-every", args.checkpoint_every, 1)
        shape = f"{len(radii)}x{len(ns)}x{replicas}"
    bar = progress_bar(args, steps, done, desc=f"sphere-md sweep {shape}") if writer else None

    def write(ds):
        if writer:
            write_netcdf(ds, out, encoding=compressed_encoding(ds))

    due = checkpoint_due(args.checkpoint_every is not None)
    with Interrupt() as interrupt:
        def on_chunk(partial):
            if due():
                write(partial)
            if bar is not None:
                bar.update((partial.sizes["time"] - 1) * int(partial.attrs["record_every"]) - bar.n)
            if interrupt.signum is not None:
                raise Stop(partial)

        started = time.perf_counter()
        try:
            with compile_time() as compiled:
                if resume_ds is not None:
                    ds = sweeps.resume_sweep(resume_ds, callback=on_chunk, where=f"--resume file {args.resume!r}")
                else:
                    import jax.numpy as jnp

                    ds = sweeps.sweep(params, radii, ns, replicas, seed=args.seed, steps=args.steps, dt=args.dt,
                                         record_every=args.record_every, integrator=args.integrator, speed=args.speed,
                                         zero_momentum=args.zero_momentum, band_width=args.band_width,
                                         trajectory=args.trajectory, chunk_steps=every, force=args.force,
                                         dtype=jnp.float64 if args.x64 else jnp.float32, callback=on_chunk,
                                         pairs=args.pairs, bidisperse=bidisperse)
        except Stop as stop:
            partial = stop.args[0]
            partial.attrs["status"] = "interrupted"
            write(partial)
            if bar is not None:
                bar.close()
            step = (partial.sizes["time"] - 1) * int(partial.attrs["record_every"])
            if writer:
                print(f"sphere-md: interrupted at step {step} of {steps}; the records so far and a checkpoint are in "
                      f"{out} (status 'interrupted'); continue with: sphere-md sweep --resume {out}", file=sys.stderr)
            return 130
        elapsed = time.perf_counter() - started
    if bar is not None:
        bar.update(steps - bar.n)
        bar.close()
    ds.attrs["wall_time_s"] = elapsed
    ds.attrs.update(compiled.as_attrs(elapsed))
    write(ds)
    members = int(ds.attrs["members"])
    if str(ds.attrs["status"]).startswith("failed"):
        if writer:
            print(f"sphere-md: sweep {ds.attrs['status']}; every record before each fault is kept in {out}",
                  file=sys.stderr)
        return 3
    if writer:
        rate = members * (steps - done) / elapsed if elapsed > 0 else float("nan")
        print(f"wrote {out}: {members} members ({shape} radius x n x replica), disks padded to {ds.attrs['n_max']}, "
              f"{steps} steps in {elapsed:.1f} s, compilation included ({rate:.3g} member-steps/s on "
              f"{ds.attrs['n_devices']} device(s); {compiled.seconds:.1f} s compiling {compiled.programs} programs, "
              f"{compiled.loaded} from the cache)")
    return 0
