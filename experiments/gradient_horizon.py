"""Where can gradients of the time-averaged kinetic energy be trusted?  (issue 6, Metz et al. 2021)

    python experiments/gradient_horizon.py OUT_DIR [--replicas 8] [--t-max 100] [--windows 2,5] ...

For the driven system (bottom parallel vibrating, theta_bot + (A/R) sin(2 pi f t)) and the objective

    J_T(p) = mean of KE(t_k) over the recorded t_k <= T              [m g d]

at horizons T from 1 to ``--t-max`` time units, with p = ``--param`` (gamma_n by default):

* autodiff: dJ_T/dp of every replica, exactly through the whole rollout (forward mode: one pass gives the
  derivative of every horizon, as the running mean of dKE(t_k)/dp);
* the remedy, truncated backpropagation (sphere_md.sensitivity, ``window`` tau): the carry's tangent is reset
  at every window start, so only the response of KE over lags < tau is kept;
* central finite differences [J_T(p + h) - J_T(p - h)] / 2h with common random numbers (the same K initial
  states at p + h and p - h), at several relative steps h / p (``--rel-h``): per replica, and of the
  ensemble mean (mean of the paired differences, stderr std / sqrt(K)).

Reported per horizon: the ensemble means and standard errors, the relative error of the ensemble-mean
autodiff gradient against each FD, the median over replicas of the single-trajectory relative error
|dJ_r/dp - FD_r| / |FD_r| (smallest h), the variance over replicas of each gradient estimator, and the
z-score (AD - FD) / sqrt(se_AD^2 + se_FD^2) of each estimator against the largest-h FD.  The trust horizon
is the first T at which the single-trajectory error exceeds ``--tolerance`` (10 %).

Writes OUT_DIR/gradient_horizon.nc and OUT_DIR/gradient_horizon.png and prints a table.  Float64 on CPU.
The default size (N = 20, R = 5, K = 8, dt = 2e-3, T up to 100) takes about 15 minutes on two busy cores.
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

from sphere_md.fd_reference import time_averages  # noqa: E402
from sphere_md.params import Params  # noqa: E402
from sphere_md.sensitivity import ensemble_states, kinetic_energy_jacobian, kinetic_energy_series  # noqa: E402

HORIZONS = (1, 2, 3, 5, 7, 10, 15, 20, 30, 50, 70, 100)


def parse_floats(text):
    return [float(x) for x in text.split(",") if x.strip()]


def running_means(series, times, horizons):
    """(..., len(horizons)): mean of ``series`` (..., T) over the records t_k <= T for each horizon T."""
    return time_averages(series, times, horizons, average_from=0.0)


def stderr(x, axis=0):
    return np.std(x, axis=axis, ddof=1) / math.sqrt(x.shape[axis])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="output folder (created)")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--radius", type=float, default=5.0)
    ap.add_argument("--replicas", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-max", type=float, default=100.0)
    ap.add_argument("--dt", type=float, default=2e-3, help="time step (t_c / 27 at the paper's K_n, gamma_n)")
    ap.add_argument("--record-every", type=int, default=50)
    ap.add_argument("--param", default="gamma_n")
    ap.add_argument("--rel-h", default="1e-4,1e-2,5e-2", help="relative FD steps h / p")
    ap.add_argument("--windows", default="2,5", help="truncation windows tau of the remedy (time units)")
    ap.add_argument("--drive-amplitude", type=float, default=0.15)
    ap.add_argument("--drive-frequency", type=float, default=2.0)
    ap.add_argument("--tolerance", type=float, default=0.1, help="single-trajectory relative error for the horizon")
    args = ap.parse_args(argv)

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = Params(radius=args.radius, drive_amplitude=args.drive_amplitude, drive_frequency=args.drive_frequency)
    steps = int(round(args.t_max / args.dt))
    steps -= steps % args.record_every
    run = dict(steps=steps, dt=args.dt, record_every=args.record_every)
    horizons = [h for h in HORIZONS if h <= args.t_max + 1e-9]
    rel_h = parse_floats(args.rel_h)
    windows = parse_floats(args.windows)
    p0 = float(getattr(params, args.param))
    states = ensemble_states(params, args.n, args.replicas, seed=args.seed, dtype=jnp.float64)
    timings = {}

    started = time.perf_counter()
    ke, jac, status = kinetic_energy_jacobian(params, states, (args.param,), **run)
    timings["autodiff"] = time.perf_counter() - started
    print(f"exact forward-mode Jacobian: {timings['autodiff']:.0f} s, {status}", flush=True)
    times = args.dt * args.record_every * np.arange(ke.shape[1])
    j = running_means(ke, times, horizons)                    # (K, H)
    g_exact = running_means(jac[..., 0], times, horizons)     # (K, H)

    g_window = {}
    for tau in windows:
        started = time.perf_counter()
        _, jac_w, status_w = kinetic_energy_jacobian(params, states, (args.param,), window=tau, **run)
        timings[f"window_{tau:g}"] = time.perf_counter() - started
        print(f"window tau = {tau:g}: {timings[f'window_{tau:g}']:.0f} s, {status_w}", flush=True)
        g_window[tau] = running_means(jac_w[..., 0], times, horizons)

    fd = {}
    for r in rel_h:
        h = r * p0
        started = time.perf_counter()
        plus, s_plus = kinetic_energy_series(params.replace(**{args.param: p0 + h}), states, **run)
        minus, s_minus = kinetic_energy_series(params.replace(**{args.param: p0 - h}), states, **run)
        timings[f"fd_{r:g}"] = time.perf_counter() - started
        print(f"FD h/p = {r:g}: {timings[f'fd_{r:g}']:.0f} s, {s_plus} / {s_minus}", flush=True)
        fd[r] = (running_means(plus, times, horizons) - running_means(minus, times, horizons)) / (2 * h)

    # --- statistics --------------------------------------------------------------------------------------
    h_small, h_big = min(rel_h), max(rel_h)
    fd_mean = {r: fd[r].mean(0) for r in rel_h}
    fd_se = {r: stderr(fd[r]) for r in rel_h}
    ad_mean, ad_se, ad_var = g_exact.mean(0), stderr(g_exact), g_exact.var(0, ddof=1)
    single_err = np.median(np.abs(g_exact - fd[h_small]) / np.abs(fd[h_small]), axis=0)
    rel_err = {r: np.abs(ad_mean - fd_mean[r]) / np.abs(fd_mean[r]) for r in rel_h}
    z_exact = (ad_mean - fd_mean[h_big]) / np.hypot(ad_se, fd_se[h_big])
    win_stats = {}
    for tau, g in g_window.items():
        mean, se = g.mean(0), stderr(g)
        win_stats[tau] = dict(mean=mean, se=se, var=g.var(0, ddof=1),
                              rel_err=np.abs(mean - fd_mean[h_big]) / np.abs(fd_mean[h_big]),
                              z=(mean - fd_mean[h_big]) / np.hypot(se, fd_se[h_big]),
                              z_paired=(g - fd[h_big]).mean(0) / stderr(g - fd[h_big]))
    bad = np.flatnonzero(~(single_err <= args.tolerance))
    trust = horizons[bad[0] - 1] if bad.size and bad[0] > 0 else (None if bad.size else horizons[-1])
    first_bad = horizons[bad[0]] if bad.size else None

    # --- output ------------------------------------------------------------------------------------------
    import xarray as xr

    from sphere_md.io import attr_value, library_versions, params_attrs, write_netcdf

    data = {
        "objective": (("replica", "horizon"), j),
        "gradient_autodiff": (("replica", "horizon"), g_exact),
        "gradient_fd": (("rel_h", "replica", "horizon"), np.stack([fd[r] for r in rel_h])),
        "single_trajectory_relative_error": ("horizon", single_err),
        "autodiff_relative_error": (("rel_h", "horizon"), np.stack([rel_err[r] for r in rel_h])),
        "autodiff_variance": ("horizon", ad_var),
        "autodiff_z": ("horizon", z_exact),
    }
    if windows:
        data["gradient_window"] = (("window", "replica", "horizon"), np.stack([g_window[t] for t in windows]))
        data["window_variance"] = (("window", "horizon"), np.stack([win_stats[t]["var"] for t in windows]))
        data["window_relative_error"] = (("window", "horizon"), np.stack([win_stats[t]["rel_err"] for t in windows]))
        data["window_z"] = (("window", "horizon"), np.stack([win_stats[t]["z"] for t in windows]))
        data["window_z_paired"] = (("window", "horizon"), np.stack([win_stats[t]["z_paired"] for t in windows]))
    ds = xr.Dataset(data, coords={"horizon": np.asarray(horizons, float), "replica": np.arange(args.replicas),
                                  "rel_h": np.asarray(rel_h), "window": np.asarray(windows)})
    attrs = {"format": "sphere_md", "kind": "gradient_horizon", **params_attrs(params), **library_versions(),
             "n": args.n, "replicas": args.replicas, "seed": args.seed, "dt": args.dt, "steps": steps,
             "record_every": args.record_every, "param": args.param, "tolerance": args.tolerance,
             "trust_horizon": trust, "first_failing_horizon": first_bad, "status": "complete",
             **{f"time_{k}_s": v for k, v in timings.items()}}
    ds.attrs = {k: attr_value(v) for k, v in attrs.items()}
    write_netcdf(ds, out / "gradient_horizon.nc")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.4))
    for r in rel_h:
        ax1.loglog(horizons, rel_err[r], "o-", label=f"ensemble AD vs FD, h/p = {r:g}")
    ax1.loglog(horizons, single_err, "k^--", label=f"single trajectory vs its FD (h/p = {h_small:g}), median")
    for tau in windows:
        ax1.loglog(horizons, win_stats[tau]["rel_err"], "s:", label=f"window tau = {tau:g} vs FD h/p = {h_big:g}")
    ax1.axhline(args.tolerance, color="gray", lw=0.8)
    ax1.set(xlabel="horizon T [sqrt(d/g)]", ylabel="relative error", title=f"d J_T / d {args.param}")
    ax1.legend(fontsize=7)
    ax2.semilogy(horizons, ad_var, "o-", label="exact autodiff")
    for tau in windows:
        ax2.semilogy(horizons, win_stats[tau]["var"], "s:", label=f"window tau = {tau:g}")
    for r in rel_h:
        ax2.semilogy(horizons, fd[r].var(0, ddof=1), "x--", lw=0.8, label=f"FD h/p = {r:g}")
    ax2.set(xlabel="horizon T", ylabel="variance over replicas", title="gradient variance")
    ax2.legend(fontsize=7)
    ax3.errorbar(horizons, fd_mean[h_big], 2 * fd_se[h_big], fmt="k.-", capsize=2, label=f"FD h/p = {h_big:g} (2 se)")
    for tau in windows:
        ax3.errorbar(horizons, win_stats[tau]["mean"], 2 * win_stats[tau]["se"], fmt="s:", capsize=2,
                     label=f"window tau = {tau:g} (2 se)")
    ax3.set_xscale("log")
    ax3.set(xlabel="horizon T", ylabel=f"d J_T / d {args.param}", title=f"ensemble mean, K = {args.replicas}")
    ax3.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "gradient_horizon.png", dpi=120)

    # --- table -------------------------------------------------------------------------------------------
    cols = ["T", "J", "AD mean", "AD se", "AD var", "1-traj err"] + [f"FD {r:g}" for r in rel_h] + \
        [f"FD se {h_big:g}", "z AD"]
    for tau in windows:
        cols += [f"win{tau:g}", "se", "z", "z_pair"]
    print(" ".join(f"{c:>11}" for c in cols))
    for k, horizon in enumerate(horizons):
        row = [horizon, j[:, k].mean(), ad_mean[k], ad_se[k], ad_var[k], single_err[k]] + \
            [fd_mean[r][k] for r in rel_h] + [fd_se[h_big][k], z_exact[k]]
        for tau in windows:
            w = win_stats[tau]
            row += [w["mean"][k], w["se"][k], w["z"][k], w["z_paired"][k]]
        print(" ".join(f"{v:>11.4g}" for v in row))
    print(f"single-trajectory gradients match FD (median rel. error <= {args.tolerance:g}) up to T = {trust}; "
          f"first failing horizon: {first_bad}")
    print(f"wrote {out / 'gradient_horizon.nc'} and {out / 'gradient_horizon.png'}")
    return ds


if __name__ == "__main__":
    main()
