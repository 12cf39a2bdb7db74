"""Calibrate gamma_n to a target two-disk restitution by gradient descent (optax) through one collision.

    python experiments/calibrate_restitution.py OUT_DIR [--targets 0.3,0.5,0.75,0.9] [--dt 1e-4] [--k-n 2000]

For each target e: sphere_md.calibration.calibrate_restitution (optax.adam on log gamma_n, loss
(e_sim - e)^2, start at the paper's gamma_n = 25) through a head-on collision of two disks on the equator
(gravity off, geodesic Verlet at dt).  Reported: the gamma_n found, the optax steps taken, the restitution
re-simulated at it, and the analytic gamma_n that inverts e = exp(-beta t_c) (physics.md section 4) with the
relative difference (finite dt and the unclamped dashpot's force jump at contact make them differ slightly,
physics.md section 2).  Also e_sim(gamma_n) and its autodiff derivative on a grid (the smooth pieces and the
small jumps where the step at which the contact ends changes).  Writes OUT_DIR/calibrate_restitution.nc and
.png, prints a table.  About a minute on one core.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from sphere_md.calibration import analytic_gamma_n, calibrate_restitution, restitution_curve  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--targets", default="0.3,0.5,0.75,0.9")
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--k-n", type=float, default=2000.0)
    ap.add_argument("--gamma-n0", type=float, default=25.0)
    ap.add_argument("--tol", type=float, default=1e-4)
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    targets = [float(x) for x in args.targets.split(",")]

    rows = []
    for e in targets:
        res = calibrate_restitution(e, k_n=args.k_n, gamma_n0=args.gamma_n0, dt=args.dt, tol=args.tol)
        rows.append(dict(target=e, gamma_n=res.values["gamma_n"], analytic=res.reference["analytic_gamma_n"],
                         relative_difference=res.reference["relative_difference"], steps=res.iterations,
                         achieved=res.achieved, converged=int(res.converged), history=res.history))
    print(f"{'target e':>9} {'gamma_n found':>14} {'analytic':>10} {'rel. diff':>10} {'steps':>6} "
          f"{'e re-simulated':>15} {'converged':>9}")
    for r in rows:
        print(f"{r['target']:>9.4g} {r['gamma_n']:>14.6g} {r['analytic']:>10.6g} {r['relative_difference']:>10.2e} "
              f"{r['steps']:>6d} {r['achieved']:>15.7f} {r['converged']:>9d}")

    grid = np.linspace(0.5 * min(r["gamma_n"] for r in rows), 1.3 * max(args.gamma_n0, max(r["gamma_n"] for r in rows)),
                       121)
    e_grid, de_grid = restitution_curve(grid, k_n=args.k_n, dt=args.dt)

    import xarray as xr

    from sphere_md.io import attr_value, library_versions, write_netcdf

    longest = max(len(r["history"]) for r in rows)
    hist = np.full((len(rows), longest, 2), np.nan)
    for i, r in enumerate(rows):
        for k, h in enumerate(r["history"]):
            hist[i, k] = (h["gamma_n"], h["restitution"])
    ds = xr.Dataset(
        {"gamma_n": ("target", [r["gamma_n"] for r in rows]),
         "analytic_gamma_n": ("target", [r["analytic"] for r in rows]),
         "relative_difference": ("target", [r["relative_difference"] for r in rows]),
         "optax_steps": ("target", [r["steps"] for r in rows]),
         "restitution_resimulated": ("target", [r["achieved"] for r in rows]),
         "converged": ("target", [r["converged"] for r in rows]),
         "history_gamma_n": (("target", "iteration"), hist[..., 0]),
         "history_restitution": (("target", "iteration"), hist[..., 1]),
         "curve_restitution": ("gamma_grid", e_grid), "curve_derivative": ("gamma_grid", de_grid)},
        coords={"target": targets, "gamma_grid": grid, "iteration": np.arange(longest)})
    ds.attrs = {k: attr_value(v) for k, v in {"format": "sphere_md", "kind": "calibrate_restitution", "dt": args.dt,
                                             "k_n": args.k_n, "gamma_n0": args.gamma_n0, "tol": args.tol,
                                             **library_versions()}.items()}
    write_netcdf(ds, out / "calibrate_restitution.nc")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    analytic_e = np.exp(-grid * np.pi / np.sqrt(2 * args.k_n - grid**2))
    a1.plot(grid, e_grid, "-", label=f"simulated, dt = {args.dt:g}")
    a1.plot(grid, analytic_e, "--", label="exp(-beta t_c)")
    for r in rows:
        a1.plot([h["gamma_n"] for h in r["history"]], [h["restitution"] for h in r["history"]], ".-", ms=4)
        a1.axhline(r["target"], color="gray", lw=0.5)
    a1.set(xlabel="gamma_n [sqrt(g/d)]", ylabel="restitution e", title="optax iterates (dots) on e_sim(gamma_n)")
    a1.legend()
    a2.plot(grid, de_grid, "-")
    a2.set(xlabel="gamma_n", ylabel="d e_sim / d gamma_n (autodiff)", title="the derivative the optimiser follows")
    fig.tight_layout()
    fig.savefig(out / "calibrate_restitution.png", dpi=120)
    print(f"wrote {out / 'calibrate_restitution.nc'} and .png; analytic check: {analytic_gamma_n(0.5, args.k_n):.6g} "
          "for e = 0.5")
    return ds


if __name__ == "__main__":
    main()
