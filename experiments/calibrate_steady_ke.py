"""Calibrate (gamma_n, k_n) so that the steady kinetic energy of a small driven system matches a target (optax).

    python experiments/calibrate_steady_ke.py OUT_DIR [--n 30] [--replicas 4] [--t-max 20] [--average-from 5]
                                              [--window 2] [--target 42] [--fd-step 0.1] [--n-stderr 1]

The system: N disks on a sphere of radius R = 5, the bottom parallel vibrating (A = 0.15 d, f = 2), the paper's
contact law.  J = the ensemble mean over K fixed initial states (common random numbers across iterations) of
the time average of KE over ``--average-from`` <= t <= ``--t-max``.  sphere_md.calibration.calibrate_steady_ke
runs optax.adam on (log gamma_n, log k_n) with loss (log J - log target)^2 and the truncated-backpropagation
gradient (window tau, the remedy of docs/sensitivity.md: the exact gradient of a 20-time-unit chaotic average
is useless, see experiments/gradient_horizon.py), or with ``--fd-step h`` central differences of the ensemble
mean at h * p (common random numbers), which the results favour (the window's dJ/dk_n has the wrong sign
here).  One target does not fix two parameters: the optimiser
stops on the level set J = target.  The answer is then re-simulated on an independent ensemble (other
seeds) to show the calibrated J holds out of sample, within its standard error.  Writes
OUT_DIR/calibrate_steady_ke.nc and .png and prints the iterations.  About 10 minutes on two busy cores.
"""

from __future__ import annotations

import argparse
import math
import os
import pathlib
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from sphere_md.calibration import calibrate_steady_ke  # noqa: E402
from sphere_md.params import Params  # noqa: E402
from sphere_md.sensitivity import ensemble_states, objective_replicas  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--radius", type=float, default=5.0)
    ap.add_argument("--replicas", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-max", type=float, default=20.0)
    ap.add_argument("--average-from", type=float, default=5.0)
    ap.add_argument("--dt", type=float, default=2e-3)
    ap.add_argument("--record-every", type=int, default=50)
    ap.add_argument("--window", type=float, default=2.0)
    ap.add_argument("--target", type=float, default=42.0)
    ap.add_argument("--gamma-n0", type=float, default=25.0)
    ap.add_argument("--k-n0", type=float, default=2000.0)
    ap.add_argument("--learning-rate", type=float, default=0.1)
    ap.add_argument("--decay", type=float, default=0.92)
    ap.add_argument("--rtol", type=float, default=0.01)
    ap.add_argument("--max-steps", type=int, default=25)
    ap.add_argument("--fd-step", type=float, default=None,
                    help="use central differences (common random numbers) at h = FD_STEP * p instead of autodiff")
    ap.add_argument("--n-stderr", type=float, default=0.0,
                    help="also stop when |J - target| <= this many standard errors of J (0: rtol only)")
    ap.add_argument("--drive-amplitude", type=float, default=0.15)
    ap.add_argument("--drive-frequency", type=float, default=2.0)
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    params = Params(radius=args.radius, gamma_n=args.gamma_n0, k_n=args.k_n0, drive_amplitude=args.drive_amplitude,
                    drive_frequency=args.drive_frequency)
    states = ensemble_states(params, args.n, args.replicas, seed=args.seed, dtype=jnp.float64)
    steps = int(round(args.t_max / args.dt))
    run = dict(steps=steps, dt=args.dt, record_every=args.record_every, average_from=args.average_from)
    started = time.perf_counter()

    def show(entry):
        print(f"step {entry['step']:>3}: gamma_n = {entry['gamma_n']:9.5g}, k_n = {entry['k_n']:9.5g}, "
              f"J = {entry['objective']:8.5g} +- {entry['objective_stderr']:.2g}, "
              f"dJ/dgamma_n = {entry['d_objective_d_gamma_n']:+.3g}, dJ/dk_n = {entry['d_objective_d_k_n']:+.3g}  "
              f"[{time.perf_counter() - started:.0f} s]", flush=True)

    res = calibrate_steady_ke(params, states, args.target, window=args.window, learning_rate=args.learning_rate,
                              decay=args.decay, rtol=args.rtol, max_steps=args.max_steps, n_stderr=args.n_stderr,
                              fd_step=args.fd_step, callback=show, **run)
    elapsed = time.perf_counter() - started
    print(res.summary(), f"({elapsed:.0f} s)")

    # Out of sample: the calibrated parameters on K fresh initial states.
    fresh = ensemble_states(params, args.n, args.replicas, seed=args.seed + 1000, dtype=jnp.float64)
    calibrated = params.replace(**res.values)
    j_fresh, status = objective_replicas(calibrated, fresh, **run)
    j_start, _ = objective_replicas(params, fresh, **run)
    se = lambda x: float(np.std(x, ddof=1) / math.sqrt(len(x)))  # noqa: E731
    print(f"independent ensemble (seeds {args.seed + 1000}..): J = {j_fresh.mean():.4g} +- {se(j_fresh):.2g} at the "
          f"calibrated parameters, {j_start.mean():.4g} +- {se(j_start):.2g} at the start; target {args.target:g} "
          f"({status})")

    import xarray as xr

    from sphere_md.io import attr_value, library_versions, params_attrs, write_netcdf

    keys = ("gamma_n", "k_n", "objective", "objective_stderr", "d_objective_d_gamma_n", "d_objective_d_k_n")
    ds = xr.Dataset({k: ("iteration", [h[k] for h in res.history]) for k in keys},
                    coords={"iteration": np.arange(len(res.history))})
    ds["objective_fresh_replicas"] = ("replica", j_fresh)
    ds["objective_fresh_start_replicas"] = ("replica", j_start)
    attrs = {"format": "sphere_md", "kind": "calibrate_steady_ke", **params_attrs(params), **library_versions(),
             "n": args.n, "replicas": args.replicas, "seed": args.seed, "target": args.target, "window": args.window,
             "steps": steps, "dt": args.dt, "record_every": args.record_every, "average_from": args.average_from,
             "n_stderr": args.n_stderr, "fd_step": args.fd_step,
             "converged": int(res.converged), "optax_steps": res.iterations, "gamma_n_found": res.values["gamma_n"],
             "k_n_found": res.values["k_n"], "wall_time_s": elapsed, "status": status}
    ds.attrs = {k: attr_value(v) for k, v in attrs.items()}
    write_netcdf(ds, out / "calibrate_steady_ke.nc")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    it = ds.iteration.values
    a1.errorbar(it, ds.objective, ds.objective_stderr, fmt="o-", capsize=2, label="J (fixed ensemble)")
    a1.axhline(args.target, color="k", lw=0.8, label="target")
    a1.set(xlabel="optax step", ylabel="J [m g d]", title="time-averaged driven KE")
    a1.legend()
    a2.plot(ds.gamma_n, ds.k_n, "o-")
    a2.set(xlabel="gamma_n", ylabel="k_n", title="path in (gamma_n, k_n)")
    fig.tight_layout()
    fig.savefig(out / "calibrate_steady_ke.png", dpi=120)
    print(f"wrote {out / 'calibrate_steady_ke.nc'} and .png")
    return ds


if __name__ == "__main__":
    main()
