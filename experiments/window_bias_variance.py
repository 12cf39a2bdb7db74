"""Windowed gradients against the tight reference: bias and variance against the window tau (issue 23, item 2).

    python experiments/window_bias_variance.py OUT_DIR --reference REF_DIR/driven/reference.nc
        [--windows 0.5,1,2,5,10] [--replicas 256] [--batch 64] [--results docs/results/window_bias_variance.md]

For each window tau the truncated forward-mode derivative (sphere_md.sensitivity.kinetic_energy_jacobian with
``window=tau``: the tangents reset at every window start) of every replica, for every parameter of the
reference at once; dJ_T/dp of a replica is the mean of its dKE(t_k)/dp over the records t_k in [t_a, T], so one
run per tau serves every horizon.  The system, its size, dt, t_a and the parameters are read from the reference
file (experiments/steady_sensitivity_reference.py), the replicas are seeded apart from the reference's (seed
``--seed``, default 10 000) so the two estimates are independent.  Each batch is saved as it finishes
(OUT_DIR/<system>/tau<tau>/batch<k>.nc): a rerun continues.

Per parameter, horizon and tau (sphere_md.gradient_error): the mean, its SE, the variance over replicas, the bias
against the reference with its 95 % interval, the MSE at the replicas run, the relative RMS error and the replicas
an RMS error of 10 % would need; then the tau of least MSE.  Written to OUT_DIR/<system>/window_errors.nc, a figure
of |bias| and SE against tau per parameter (window_bias_variance.png) and, with ``--results``, a markdown table.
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

from batch_files import cached_batch, write_text  # noqa: E402  (experiments/, the script's own folder)

from sphere_md.fd_reference import time_averages  # noqa: E402
from sphere_md.gradient_error import best_window, estimator_error  # noqa: E402
from sphere_md.io import attr_value, params_from_attrs, write_netcdf  # noqa: E402
from sphere_md.sensitivity import ensemble_states, kinetic_energy_jacobian  # noqa: E402


def floats(text):
    return [float(x) for x in text.split(",") if x.strip()]


def run_batch(path: pathlib.Path, params, names, states, tau: float, run: dict) -> xr.Dataset:
    """The windowed Jacobian dKE(t_k)/dp (replica, record, param) of one batch, cached in ``path``."""

    def compute():
        _, jac, status = kinetic_energy_jacobian(params, states, tuple(names), window=tau, **run)
        if status != "complete":
            raise RuntimeError(f"{path}: the run stopped: {status}")
        return xr.Dataset({"jacobian": (("replica", "record", "param"), jac)}, coords={"param": list(names)},
                          attrs={"window": tau})

    return cached_batch(path, compute)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="output folder (created; a rerun continues from its batches)")
    ap.add_argument("--reference", required=True, help="reference.nc of experiments/steady_sensitivity_reference.py")
    ap.add_argument("--windows", default="0.5,1,2,5,10", help="windows tau [sqrt(d/g)], multiples of record_every dt")
    ap.add_argument("--replicas", type=int, default=256)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seed", type=int, default=10_000)
    ap.add_argument("--results", help="write the markdown table here")
    args = ap.parse_args(argv)

    with xr.open_dataset(args.reference) as ref:
        ref = ref.load()
    params = params_from_attrs(ref.attrs)
    n, dt, average_from = int(ref.attrs["n"]), float(ref.attrs["dt"]), float(ref.attrs["average_from"])
    steps, record_every = int(ref.attrs["steps"]), int(ref.attrs["record_every"])
    names = list(dict.fromkeys(str(p) for p in ref.param.values))
    horizons = sorted(set(float(h) for h in ref.horizon.values))
    system = "driven" if float(params.drive_amplitude) > 0 else "settling"
    out = pathlib.Path(args.out) / system
    run = dict(steps=steps, dt=dt, record_every=record_every)
    times = dt * record_every * np.arange(steps // record_every + 1)
    windows = floats(args.windows)
    starts = list(range(0, args.replicas, args.batch))
    batch_states = [ensemble_states(params, n, min(args.batch, args.replicas - first), seed=args.seed + first,
                                    dtype=jnp.float64) for first in starts]
    gradients, wall = {}, 0.0
    started = time.perf_counter()
    for tau in windows:
        parts = []
        for b, states in enumerate(batch_states):
            ds = run_batch(out / f"tau{tau:g}" / f"batch{b:04d}.nc", params, names, states, tau, run)
            wall += float(ds.attrs["wall_time_s"])
            parts.append(ds.jacobian.values)
            print(f"[{time.perf_counter() - started:7.0f} s] tau = {tau:g} batch {b + 1}/{len(starts)}", flush=True)
        jac = np.concatenate(parts)                                    # (K, records, params)
        gradients[tau] = time_averages(np.moveaxis(jac, 1, -1), times, horizons, average_from)   # (K, P, H)

    rows = []
    for p, name in enumerate(names):
        for k, horizon in enumerate(horizons):
            sel = (ref.param.values == name) & (np.abs(ref.horizon.values - horizon) < 1e-9)
            value, stderr = float(ref.value.values[sel][0]), float(ref.stderr.values[sel][0])
            errors = {tau: estimator_error(gradients[tau][:, p, k], value, stderr) for tau in windows}
            best = best_window(errors)
            for tau in windows:
                rows.append(dict(param=name, horizon=horizon, window=tau, reference=value,
                                 reference_stderr=stderr, best=tau == best, **errors[tau]))
    text = table(rows, args, wall, system)
    print(text)
    keys = ("horizon", "window", "reference", "reference_stderr", "mean", "stderr", "variance", "bias",
            "bias_stderr", "bias_ci_low", "bias_ci_high", "mse", "relative_rmse")
    ds = xr.Dataset({key: ("row", np.asarray([row[key] for row in rows], float)) for key in keys})
    ds["param"] = ("row", np.asarray([row["param"] for row in rows]))
    ds["best"] = ("row", np.asarray([int(row["best"]) for row in rows]))
    ds["replicas_needed"] = ("row", np.asarray([row["replicas_needed"] or -1 for row in rows]),
                             {"long_name": "replicas for a 10 % RMS error (-1: the bias alone exceeds it)"})
    ds.attrs = {k: attr_value(v) for k, v in {"format": "sphere_md", "kind": "window_bias_variance",
                                               "reference": str(args.reference), "replicas": args.replicas,
                                               "seed": args.seed, "simulation_wall_time_s": wall}.items()}
    write_netcdf(ds, out / "window_errors.nc")
    figure(rows, names, horizons, out / "window_bias_variance.png")
    if args.results:
        write_text(args.results, text)
    return 0


def table(rows, args, wall, system) -> str:
    lines = [f"# Windowed gradients against the reference: {system} bed", "",
             f"`python experiments/window_bias_variance.py OUT --reference {args.reference} --windows {args.windows} "
             f"--replicas {args.replicas}`; simulation wall time {wall:.0f} s.  Bias = windowed mean - reference "
             "(95 % interval); RMS = sqrt(bias^2 + var / K) / |reference|; K(10 %) = the replicas for a 10 % RMS "
             "error (none: the bias alone is larger).  * = least MSE.", "",
             "| param | T | tau | reference | windowed | bias [95 % CI] | SD over replicas | RMS / abs | K(10 %) |",
             "|---|---:|---:|---:|---:|---|---:|---:|---:|"]
    for r in rows:
        needed = "none" if r["replicas_needed"] is None else str(r["replicas_needed"])
        lines.append(f"| {r['param']} | {r['horizon']:g} | {r['window']:g}{' *' if r['best'] else ''} | "
                     f"{r['reference']:.4g} +- {r['reference_stderr']:.2g} | {r['mean']:.4g} +- {r['stderr']:.2g} | "
                     f"{r['bias']:+.3g} [{r['bias_ci_low']:.3g}, {r['bias_ci_high']:.3g}] | "
                     f"{np.sqrt(r['variance']):.3g} | {r['relative_rmse']:.1%} | {needed} |")
    return "\n".join(lines) + "\n"


def figure(rows, names, horizons, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    horizon = 50.0 if 50.0 in horizons else horizons[len(horizons) // 2]
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 3.8), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        sel = [r for r in rows if r["param"] == name and r["horizon"] == horizon]
        tau = [r["window"] for r in sel]
        ax.loglog(tau, [abs(r["bias"]) for r in sel], "o-", label="|bias|")
        ax.loglog(tau, [r["stderr"] for r in sel], "s--", label="SE of the mean")
        ax.loglog(tau, [np.sqrt(r["variance"]) for r in sel], "x:", label="SD over replicas")
        ax.axhline(abs(sel[0]["reference"]) * 0.1, color="gray", lw=0.8, label="10 % of the reference")
        ax.set(xlabel="window tau [sqrt(d/g)]", title=f"d J_T / d {name}, T = {horizon:g}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
