"""A tight finite-difference reference for steady-state sensitivities (issue 23, item 1).

    python experiments/steady_sensitivity_reference.py OUT_DIR [--system driven|settling] [--replicas 1024]
        [--batch 128] [--params gamma_n,gamma_s,k_n] [--rel-h 0.02,0.05,0.1] [--horizons 20,50,100]
        [--average-from 5] [--results docs/results/steady_sensitivity_reference.md]

The objective is the users' steady kinetic energy: J_T(p) = the mean of the total KE over the recorded
t in [t_a, T] (``--average-from`` t_a, default 5 time units, past the settling transient) [m g d].  For each
parameter p and relative step h / p of ``--rel-h``, every replica runs at p + h and at p - h from the same initial
state (common random numbers); one pair of runs gives every horizon T at once (the KE series is kept).  The
replicas run as vmapped batches (sphere_md.sensitivity.kinetic_energy_series: a batch is one program), each batch
written to OUT_DIR/<system>/<param>/h<rel_h>/batch<k>.nc as it finishes: a rerun continues where one stopped.

Systems: ``driven``, the bed of experiments/gradient_horizon.py (N = 24 disks, R = 5, the bottom parallel
vibrating with A = 0.15 d at f = 2, the paper's contact law), and ``settling``, the same band undriven (the disks
fall and pile, J_T is the late KE of a settling pile).  float64 (``--float32`` halves the cost; the chaos-
decorrelated noise, not round-off, sets the error past the horizon).

The table (sphere_md.fd_reference): per system, parameter and horizon, the estimate at the step chosen by
choose_step (the largest h consistent with the smallest h, paired over the same replicas), its standard error, the
95 % Student-t interval, SE / |value|, the replicas, and the verdict: resolved (SE <= 10 % of the value), zero (the
interval holds 0 at these replicas) or unresolved (with the replicas it would need).  Printed, written to
OUT_DIR/<system>/reference.nc and, with ``--results``, as markdown with the command and wall time.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

if "--float32" not in sys.argv:
    jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from batch_files import cached_batch, write_text  # noqa: E402  (experiments/, the script's own folder)

from sphere_md.fd_reference import central_difference, choose_step, step_difference, time_averages  # noqa: E402
from sphere_md.io import attr_value, library_versions, params_attrs, write_netcdf  # noqa: E402
from sphere_md.params import Params  # noqa: E402
from sphere_md.sensitivity import ensemble_states, kinetic_energy_series  # noqa: E402

SYSTEMS = {"driven": dict(drive_amplitude=0.15, drive_frequency=2.0), "settling": {}}


def floats(text):
    return [float(x) for x in text.split(",") if x.strip()]


def run_batch(path: pathlib.Path, params: Params, name: str, h: float, states, run: dict) -> xr.Dataset:
    """KE series of one batch at p + h and p - h (same states), cached in ``path``."""
    value = float(getattr(params, name))

    def compute():
        series = {}
        for sign, label in ((1, "plus"), (-1, "minus")):
            ke, status = kinetic_energy_series(params.replace(**{name: value + sign * h}), states, **run)
            if status != "complete":
                raise RuntimeError(f"{path}: the run at {name} = {value + sign * h:g} stopped: {status}")
            series[label] = ke
        return xr.Dataset({f"kinetic_energy_{k}": (("replica", "record"), v, {"units": "m g d"})
                           for k, v in series.items()}, attrs={"param": name, "h": h})

    return cached_batch(path, compute)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="output folder (created; a rerun continues from its batches)")
    ap.add_argument("--system", choices=sorted(SYSTEMS), default="driven")
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--radius", type=float, default=5.0)
    ap.add_argument("--replicas", type=int, default=1024)
    ap.add_argument("--batch", type=int, default=128, help="replicas per vmapped program")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--params", default="gamma_n,gamma_s,k_n")
    ap.add_argument("--rel-h", default="0.02,0.05,0.1", help="relative steps h / p (scanned; see choose_step)")
    ap.add_argument("--horizons", default="20,50,100", help="averaging horizons T [sqrt(d/g)]")
    ap.add_argument("--average-from", type=float, default=5.0, help="t_a: the average starts here")
    ap.add_argument("--dt", type=float, default=2e-3)
    ap.add_argument("--record-every", type=int, default=50)
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--results", help="write the markdown table here")
    args = ap.parse_args(argv)
    if args.replicas < 2 or args.batch < 1:
        ap.error(f"--replicas {args.replicas} / --batch {args.batch}: at least 2 replicas and 1 per batch")
    horizons, rel_h, names = floats(args.horizons), floats(args.rel_h), args.params.split(",")
    if not 0 <= args.average_from < min(horizons):
        ap.error(f"--average-from {args.average_from:g} must lie in [0, {min(horizons):g}) (the shortest horizon)")

    out = pathlib.Path(args.out) / args.system
    dtype = jnp.float32 if args.float32 else jnp.float64
    params = Params(radius=args.radius, **SYSTEMS[args.system])
    steps = int(round(max(horizons) / args.dt))
    steps -= steps % args.record_every
    run = dict(steps=steps, dt=args.dt, record_every=args.record_every)
    times = args.dt * args.record_every * np.arange(steps // args.record_every + 1)
    starts = list(range(0, args.replicas, args.batch))
    # one ensemble per batch, the same for every parameter and step (common random numbers across them too)
    batch_states = [ensemble_states(params, args.n, min(args.batch, args.replicas - first), seed=args.seed + first,
                                    dtype=dtype) for first in starts]
    started = time.perf_counter()
    rows, wall = [], 0.0
    for name in names:
        p0 = float(getattr(params, name))
        plus, minus = {}, {}
        for r in rel_h:
            h = r * p0
            parts = []
            for b, states in enumerate(batch_states):
                ds = run_batch(out / name / f"h{r:g}" / f"batch{b:04d}.nc", params, name, h, states, run)
                wall += float(ds.attrs["wall_time_s"])
                parts.append(ds)
                print(f"[{time.perf_counter() - started:7.0f} s] {args.system} {name} h/p = {r:g} batch "
                      f"{b + 1}/{len(starts)}", flush=True)
            plus[h] = time_averages(np.concatenate([d.kinetic_energy_plus.values for d in parts]), times, horizons,
                                    args.average_from)
            minus[h] = time_averages(np.concatenate([d.kinetic_energy_minus.values for d in parts]), times,
                                     horizons, args.average_from)
        for k, horizon in enumerate(horizons):
            plus_k, minus_k = ({s: v[:, k] for s, v in runs.items()} for runs in (plus, minus))
            h = choose_step(plus_k, minus_k)
            est = central_difference(plus_k[h], minus_k[h], h)
            moved = step_difference(plus_k, minus_k, h)
            rows.append(dict(system=args.system, param=name, horizon=horizon, h=h, rel_h=h / p0, step_moved=moved,
                             p0=p0, **est))
    text = table(rows, args, wall)
    print(text)
    ds = xr.Dataset({key: ("row", np.asarray([row[key] for row in rows], float))
                     for key in ("horizon", "h", "rel_h", "value", "stderr", "ci_low", "ci_high", "relative_se")},
                    coords={"row": np.arange(len(rows))})
    for key, field in (("step_change", "mean"), ("step_change_low", "ci_low"), ("step_change_high", "ci_high")):
        ds[key] = ("row", np.asarray([np.nan if row["step_moved"] is None else row["step_moved"][field]
                                      for row in rows], float))
    ds["param"] = ("row", np.asarray([row["param"] for row in rows]))
    ds["verdict"] = ("row", np.asarray([row["verdict"] for row in rows]))
    ds.attrs = {k: attr_value(v) for k, v in {"format": "sphere_md", "kind": "steady_sensitivity_reference",
                                               **params_attrs(params), **library_versions(), "n": args.n,
                                               "replicas": args.replicas, "dt": args.dt, "steps": steps,
                                               "record_every": args.record_every, "seed": args.seed,
                                               "average_from": args.average_from, "simulation_wall_time_s": wall,
                                               "dtype": "float32" if args.float32 else "float64"}.items()}
    write_netcdf(ds, out / "reference.nc")
    if args.results:
        write_text(args.results, text)
    return 0


def table(rows, args, wall) -> str:
    """The markdown table of :func:`main`'s rows, with the command and the simulation wall time."""
    lines = [f"# Steady-state sensitivity reference: {args.system} bed", "",
             "`python experiments/steady_sensitivity_reference.py OUT --system "
             f"{args.system} --replicas {args.replicas} --params {args.params} --rel-h {args.rel_h} "
             f"--horizons {args.horizons} "
             f"--average-from {args.average_from:g}` (N = {args.n}, R = {args.radius:g}, dt = {args.dt:g}, "
             f"{'float32' if args.float32 else 'float64'}); simulation wall time {wall:.0f} s.", "",
             "J_T = mean KE over t in [t_a, T]; dJ_T/dp by central differences with common random numbers; h by "
             "sphere_md.fd_reference.choose_step; 95 % Student-t interval.  The last column: the paired change "
             "of the estimate from the next smaller step to the one chosen (sphere_md.fd_reference.step_difference), "
             "95 % interval: a bound on the step's O(h^2) bias that the scan accepted.", "",
             "| param | T | h / p | dJ/dp | SE | SE / abs | 95 % CI | replicas | verdict | change from the smaller h |",
             "|---|---:|---:|---:|---:|---:|---|---:|---|---|"]
    for r in rows:
        verdict = r["verdict"] + (f" (needs ~{r['replicas_needed']})" if r["verdict"] == "unresolved" else "")
        moved = r.get("step_moved")
        change = "–" if moved is None else (f"{moved['mean']:.3g} [{moved['ci_low']:.3g}, {moved['ci_high']:.3g}] "
                                           f"(from h / p = {moved['h_prev'] / r['p0']:g})")
        lines.append(f"| {r['param']} | {r['horizon']:g} | {r['rel_h']:g} | {r['value']:.4g} | {r['stderr']:.2g} | "
                     f"{r['relative_se']:.1%} | [{r['ci_low']:.3g}, {r['ci_high']:.3g}] | {r['replicas']} | "
                     f"{verdict} | {change} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
