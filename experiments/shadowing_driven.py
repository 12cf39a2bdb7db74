"""Shadowing (NILSS) derivatives of the driven bed's steady KE against the finite-difference reference (issue 23).

    python experiments/shadowing_driven.py OUT_DIR [--reference REF.nc] [--replicas 8] [--unstable 64]
        [--horizon 50] [--segment 100] [--results docs/results/shadowing_driven.md]

The system of experiments/steady_sensitivity_reference.py (driven bed, N = 24, R = 5, A = 0.15 d, f = 2, dt =
0.002, float64, all pairs), each replica spun up to t_a = 5 without derivatives, then NILSS
(sphere_md.shadowing.nilss) over [t_a, T] with m homogeneous tangents for dJ_T/d(gamma_n, gamma_s, k_n), J_T the
mean KE over [t_a, T] (every step).  m must reach past the positive Lyapunov exponents: each replica's file keeps
its first m exponents (per time unit), and the table gives the m-th and the count of positive ones.  Replicas are
seeded apart from the reference's (``--seed``, default 20 000) and cached one per file (OUT_DIR/replica<k>.nc): a
rerun continues.  Per parameter: the replicas' mean and SE, a 95 % Student-t interval, the reference's value at
the same T, and whether they agree within 2 combined SE (Welch).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from batch_files import cached_batch, publish  # noqa: E402  (experiments/, the script's own folder)

from sphere_md.fd_reference import mean_interval  # noqa: E402
from sphere_md.gradient_error import agreement, estimator_error  # noqa: E402
from sphere_md.params import Params  # noqa: E402
from sphere_md.run_config import RunConfig  # noqa: E402
from sphere_md.sensitivity import ensemble_states  # noqa: E402
from sphere_md.shadowing import steady_state_shadowing  # noqa: E402

PARAMS = ("gamma_n", "gamma_s", "k_n")


def one_replica(params, n, seed, dt, average_from, horizon, unstable, segment):
    """One replica's NILSS (sphere_md.shadowing.steady_state_shadowing: the spin-up to average_from, then the
    tangents over [average_from, horizon]), as a Dataset."""
    states = ensemble_states(params, n, 1, seed=seed, dtype=jnp.float64)
    config = RunConfig(steps=int(round(horizon / dt)), dt=dt, record_every=50, pairs="all")
    started = time.perf_counter()
    value, gradient, exponents, norm = steady_state_shadowing(params, states, PARAMS, config, average_from,
                                                              unstable, segment, seed=seed)
    return xr.Dataset({"gradient": ("param", gradient[0]), "shadow_norm": ("param", norm[0]),
                       "exponents": ("direction", exponents[0])},
                      coords={"param": list(PARAMS)},
                      attrs={"value": float(value[0]), "seed": seed, "unstable": unstable, "segment": segment,
                             "horizon": horizon, "average_from": average_from, "dt": dt,
                             "wall_time_s": time.perf_counter() - started})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--reference", help="reference.nc of experiments/steady_sensitivity_reference.py")
    ap.add_argument("--replicas", type=int, default=8)
    ap.add_argument("--unstable", type=int, default=64)
    ap.add_argument("--horizon", type=float, default=50.0)
    ap.add_argument("--average-from", type=float, default=5.0)
    ap.add_argument("--segment", type=int, default=100, help="steps per segment")
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--radius", type=float, default=5.0)
    ap.add_argument("--dt", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=20_000)
    ap.add_argument("--results")
    args = ap.parse_args(argv)
    params = Params(radius=args.radius, drive_amplitude=0.15, drive_frequency=2.0).astype(jnp.float64)
    out = pathlib.Path(args.out)
    replicas = []
    for k in range(args.replicas):
        path = out / f"replica{k:03d}_m{args.unstable}_T{args.horizon:g}.nc"
        ds = cached_batch(path, lambda k=k: one_replica(params, args.n, args.seed + k, args.dt, args.average_from,
                                                       args.horizon, args.unstable, args.segment))
        replicas.append(ds)
        print(f"replica {k + 1}/{args.replicas}: {ds.gradient.values} ({float(ds.attrs['wall_time_s']):.0f} s)",
              flush=True)
    grads = np.stack([d.gradient.values for d in replicas])
    exponents = np.stack([d.exponents.values for d in replicas]).mean(axis=0)
    reference = None
    if args.reference:
        with xr.open_dataset(args.reference) as ref:
            reference = {str(p): (float(v), float(s)) for p, v, s, h in zip(ref.param.values, ref.value.values,
                                                                           ref.stderr.values, ref.horizon.values,
                                                                           strict=True) if float(h) == args.horizon}
    wall = sum(float(d.attrs["wall_time_s"]) for d in replicas)
    lines = ["# Shadowing (NILSS) against the finite-difference reference: the driven bed", "",
             f"`python experiments/shadowing_driven.py OUT --replicas {args.replicas} --unstable {args.unstable} "
             f"--horizon {args.horizon:g} --segment {args.segment}` (N = {args.n}, R = {args.radius:g}, dt = "
             f"{args.dt:g}, float64; J = mean KE over [{args.average_from:g}, {args.horizon:g}]); {wall:.0f} s of "
             f"NILSS in all.  Lyapunov exponents (mean over replicas, per time unit): largest "
             f"{exponents.max():.3g}, the m-th {exponents[-1]:.3g}, {int(np.sum(exponents > 0))} of the {args.unstable} "
             "positive.", "",
             "Verdict (sphere_md.gradient_error.agreement): *agrees* when the Welch 95 % interval of NILSS minus the "
             "reference holds 0 and the difference is within 10 % of the reference, *disagrees* when the interval "
             "excludes 0, else *inconclusive*.", "",
             "| param | NILSS mean | SE | 95 % CI | reference | its SE | difference, 95 % CI (Welch) | verdict |",
             "|---|---:|---:|---|---:|---:|---|---|"]
    for k, name in enumerate(PARAMS):
        mean, se, half = mean_interval(grads[:, k])
        own = f"| {name} | {mean:.4g} | {se:.2g} | [{mean - half:.3g}, {mean + half:.3g}] |"
        if reference and name in reference:
            value, ref_se = reference[name]
            error = estimator_error(grads[:, k], value, ref_se)
            lines.append(f"{own} {value:.4g} | {ref_se:.2g} | {error['bias']:.3g} [{error['bias_ci_low']:.3g}, "
                         f"{error['bias_ci_high']:.3g}] | {agreement(error, value)} |")
        else:
            lines.append(f"{own} – | – | – | – |")
    return publish("\n".join(lines) + "\n", args.results)


if __name__ == "__main__":
    sys.exit(main())
