"""``sphere-md sensitivity``: the time-averaged kinetic energy and its derivatives (contract.md, issue 6).

    sphere-md sensitivity --out SENS.nc --wrt gamma_n,gamma_s,k_n [--average-from T] [--replicas K]
                          [--mode reverse|forward] [--pair-backward blocked|autodiff] [--window TAU]
                          [--method window|shadowing [--unstable M] [--segment-steps L]]
                          [model options] [run options]

The objective is the mean of the recorded kinetic energy over ``time >= T`` (exactly the mean of a ``sphere-md
run`` file's ``kinetic_energy`` there, same options and seed); its derivatives come from automatic
differentiation through the whole run (:func:`sphere_md.sensitivity.sensitivity`).  With ``--replicas K``
(seeds S .. S+K-1, each the state ``run --seed S+r`` draws) the file holds ensemble means and ``*_stderr``.
Beyond a few time units the exact derivative of one chaotic trajectory stops describing the ensemble's
sensitivity; ``--window TAU`` gives the truncated-backpropagation estimator instead, ``--method shadowing`` the
least-squares shadowing one (NILSS over [T, end], all pairs; docs/sensitivity.md says when to trust which).
Exit status: 0 done, 2 bad input, 3 a replica stopped by a guard (file written, status 'failed: ...').
"""

from __future__ import annotations

import math
import sys
import time

from sphere_md.cli.options import (
    MODEL_DEFAULTS,
    _float,
    _int,
    add_model_options,
    add_run_options,
    format_bidisperse,
    params_from_args,
    parse_bidisperse,
    resolve_latitude,
    run_attrs,
)
from sphere_md.cli.run import check_output_path
from sphere_md.initial import FORCED_AREA_FRACTION, MAX_AREA_FRACTION, bidisperse_diameters_for
from sphere_md.integrators import available
from sphere_md.io import write_netcdf
from sphere_md.sensitivity import check_wrt, ensemble_states, sensitivity
from sphere_md.simulation import resolve_pairs
from sphere_md.validation import (
    InputError,
    check_int,
    check_packing,
    check_range,
    check_time_step,
    validate_all,
    validate_params,
    validate_run_options,
)


def add_parser(sub):
    p = sub.add_parser("sensitivity", help="time-averaged KE and its derivatives by autodiff, written to SENS.nc",
                       description="Compute the time average of the kinetic energy over time >= --average-from and "
                       "its derivatives with respect to the --wrt parameters by automatic differentiation through "
                       "the whole run, and write a netCDF file (contract.md). With --replicas K: ensemble means and "
                       "standard errors. Exit status: 0 done, 2 bad input, 3 a replica stopped by a guard.")
    p.add_argument("--out", required=False, default=None, help="output netCDF file (written atomically)")
    g = p.add_argument_group("sensitivity")
    g.add_argument("--wrt", default="gamma_n,gamma_s,k_n",
                   help="comma-separated parameters: gamma_n, gamma_s, k_n, mu, wall_restitution (or any model "
                        "parameter: radius, latitude, gravity, drive_amplitude, drive_frequency); default "
                        "gamma_n,gamma_s,k_n")
    g.add_argument("--average-from", type=_float, default=0.0,
                   help="average the kinetic energy over recorded times >= T, in sqrt(d/g) (default 0)")
    g.add_argument("--replicas", type=_int, default=1, help="ensemble size K; replica r uses seed --seed + r (1)")
    g.add_argument("--mode", choices=("reverse", "forward"), default="reverse",
                   help="reverse (one backward pass for all parameters, nested remat; default) or forward "
                        "(one tangent per parameter, memory independent of the run length)")
    g.add_argument("--pair-backward", choices=("blocked", "autodiff"), default="blocked",
                   help="reverse mode's derivative of the all-pairs loop: blocked (a custom VJP recomputing the "
                        "law in chunks of pairs, ~1.7x less memory; default) or autodiff (JAX's own); the same "
                        "numbers either way")
    g.add_argument("--window", type=_float, default=None, metavar="TAU",
                   help="truncated backpropagation: cut the derivative's memory every TAU time units (a multiple "
                        "of --record-every * --dt); the estimator to use past the chaos horizon (docs/sensitivity.md)")
    g.add_argument("--method", choices=("window", "shadowing"), default="window",
                   help="window: differentiate the rollout (exact, or truncated with --window; default); shadowing: "
                        "non-intrusive least-squares shadowing over t >= --average-from (sphere_md.shadowing; all "
                        "pairs, forward tangents; the file's attributes give the Lyapunov exponents it found)")
    g.add_argument("--unstable", type=_int, default=64, metavar="M",
                   help="shadowing: homogeneous tangents, at least the positive Lyapunov exponents (64)")
    g.add_argument("--segment-steps", type=_int, default=100, metavar="L",
                   help="shadowing: steps between two QR factorisations of the tangents (100)")
    add_model_options(p, bidisperse=True)
    add_run_options(p)
    p.set_defaults(func=sensitivity_command, parser=p)
    return p


def prepare(args):
    """(params, states, sensitivity keyword options, file attributes) from the parsed options; InputError if bad."""
    import jax.numpy as jnp

    if args.out is None:
        raise InputError("--out is required (the output file, e.g. --out sens.nc)")

    check_output_path(args.out)
    if args.integrator not in available():
        raise InputError(f"--integrator must be one of {', '.join(available())}, got {args.integrator!r}")
    try:
        wrt = check_wrt(args.wrt)
    except ValueError as exc:
        raise InputError(f"--wrt {args.wrt!r}: {exc}") from None
    radius = MODEL_DEFAULTS["radius"] if args.radius is None else args.radius
    latitude = resolve_latitude(args, radius)
    n = MODEL_DEFAULTS["n"] if args.n is None else args.n
    params = validate_params(params_from_args(args, radius, latitude))
    bidisperse = None if args.bidisperse is None else parse_bidisperse(args.bidisperse)
    if bidisperse is None:
        steps, dt, record_every = validate_all(params, n=n, steps=args.steps, dt=args.dt,
                                               record_every=args.record_every, speed=args.speed, force=args.force)
    else:  # as sphere-md run: the dt check with the lightest disks, the packing with the drawn sizes
        steps, dt, record_every = validate_run_options(args.steps, args.dt, args.record_every, n, args.speed)
        sizes = bidisperse_diameters_for(bidisperse, check_int("--n", n, 1), args.seed)
        check_time_step(params, dt, args.force, mass=sizes**2)
        check_packing(params, n, args.force, diameter=sizes)
    if steps == 0:
        raise InputError("--steps 0: the objective is a time average over the run, so sensitivity needs --steps >= 1")
    replicas = check_int("--replicas", args.replicas, 1)
    last = steps * dt
    average_from = check_range("--average-from", args.average_from, 0.0, last)
    window = None
    if args.window is not None:
        window = check_range("--window", args.window, 0.0, None, low_open=True)
        per_record = record_every * dt
        ratio = window / per_record
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
            raise InputError(f"--window {window:g} must be a multiple of --record-every * --dt = {per_record:g}")
    dtype = jnp.float64 if args.x64 else jnp.float32
    states = ensemble_states(params, n, replicas, seed=args.seed, speed=args.speed, zero_momentum=args.zero_momentum,
                             dtype=dtype, max_area_fraction=FORCED_AREA_FRACTION if args.force else MAX_AREA_FRACTION,
                             bidisperse=bidisperse)
    options = dict(wrt=wrt, steps=steps, dt=dt, record_every=record_every, average_from=average_from,
                   integrator=args.integrator, mode=args.mode, window=window, pairs=args.pairs,
                   pair_backward=args.pair_backward, method=args.method, unstable=args.unstable,
                   segment_steps=args.segment_steps)
    attrs = run_attrs(args)

    attrs["pairs"] = resolve_pairs(args.pairs, n, params.spin)   # the choice made (auto: the list from 64 disks)
    attrs["bidisperse"] = format_bidisperse(bidisperse)
    attrs.update(kind="sensitivity", n=n, latitude=latitude, replicas=replicas,
                 band_width=2 * radius * math.radians(latitude), window="none" if window is None else window)
    return params, states, options, attrs


def table(result) -> str:
    """A short text table: the objective and each derivative, with the standard error when K > 1."""
    k = result.objective_replicas.shape[0]
    rows = [("objective", result.objective, result.objective_stderr)]
    rows += [(f"d objective / d {name}", result.gradient[name], result.gradient_stderr[name]) for name in result.gradient]
    width = max(len(r[0]) for r in rows)
    head = f"{'quantity':<{width}}  {'value':>14}" + (f"  {'stderr':>11}" if k > 1 else "")
    lines = [head, "-" * len(head)]
    for name, value, err in rows:
        lines.append(f"{name:<{width}}  {value:>14.6g}" + (f"  {err:>11.3g}" if k > 1 else ""))
    return "\n".join(lines)


def sensitivity_command(args) -> int:
    params, states, options, attrs = prepare(args)
    started = time.perf_counter()
    result = sensitivity(params, states, **options)
    elapsed = time.perf_counter() - started
    ds = result.to_xarray({**attrs, "seed": args.seed, "wall_time_s": elapsed})
    write_netcdf(ds, args.out)
    if result.status != "complete":
        print(f"sphere-md: sensitivity {result.status}; the numbers in {args.out} are those of the frozen "
              "trajectory", file=sys.stderr)
        return 3
    k = result.objective_replicas.shape[0]
    print(f"wrote {args.out}: {attrs['n']} disks, R = {float(params.radius):g}, {options['steps']} steps, "
          f"{k} replica{'s' if k > 1 else ''}, "
          + (f"shadowing (m = {options['unstable']}, {result.options['positive_exponents']} positive Lyapunov "
             f"exponents found)" if options["method"] == "shadowing" else f"{options['mode']} mode")
          + (f", window {options['window']:g}" if options["window"] is not None else "")
          + f", average over t >= {options['average_from']:g}, {elapsed:.1f} s (compilation included)")
    print(table(result))
    return 0
