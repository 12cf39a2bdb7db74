"""KE(t) and the energy audit for Verlet, Gear and the two ablations of physics.md section 3 (issue 3).

    python experiments/integrators_and_ablations.py OUT_DIR [--duration 20] [--radius 10] [--n 200] ...

On the paper's setup (R = 10, N = 200, the model defaults of contract.md) every variant starts from the same
random state (``--seed``) and runs for ``--duration`` time units: the two correct integrators (``verlet``,
``gear``) and each ablation through both (``verlet/no-connection``, ``gear/no-connection``,
``verlet/frame-difference``, ``gear/frame-difference``).  Writes

    OUT_DIR/integrators_and_ablations.nc   series over (variant, time): kinetic_energy, potential_energy,
                                            total_energy, dissipated_energy, audit_residual = E + W - E0,
                                            mechanical-energy change E - E0, kinetic_energy_rotation,
                                            angular_momentum_z, n_contacts, max_pair_dissipative_power
    OUT_DIR/integrators_and_ablations.png  KE(t), the audit residual and E(t) - E(0) for each variant
    OUT_DIR/summary.txt                    the table printed at the end

Units: m = g = d = 1, time in sqrt(d/g), energies in m g d.  Float64 unless ``--float32``.
The default duration is 20, not 100: with all pairs (N = 200, 40 000 pairs) a step costs ~3 ms on the
2-core CI machine, so six variants of 100 time units at dt = 1e-3 take ~30 min; 20 units take ~6 min.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

VARIANTS = ("verlet", "gear", "verlet/no-connection", "gear/no-connection", "verlet/frame-difference",
            "gear/frame-difference")
SERIES = ("kinetic_energy", "potential_energy", "total_energy", "dissipated_energy", "injected_energy", "n_contacts",
          "angular_momentum_z", "kinetic_energy_rotation", "max_pair_power")


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="output folder (created if missing)")
    p.add_argument("--duration", type=float, default=20.0, help="simulated time per variant (default 20)")
    p.add_argument("--dt", type=float, default=1e-3)
    p.add_argument("--record-every", type=int, default=100, help="steps between records (default 100)")
    p.add_argument("--radius", type=float, default=10.0)
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--zero-momentum", action="store_true", help="start with zero net L_z")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated subset of " + ", ".join(VARIANTS))
    p.add_argument("--float32", action="store_true", help="single precision (default: float64)")
    p.add_argument("--replot", action="store_true", help="only redraw the PNG and summary from OUT's netCDF")
    args = p.parse_args(argv)
    args.variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        p.error(f"unknown variant(s) {unknown}; choose from {', '.join(VARIANTS)}")
    return args


def split_variant(name):
    integrator, _, ablation = name.partition("/")
    return integrator, ablation or "none"


def run_variants(args):
    """Run every variant; return (time, {variant: series dict padded with NaN past a fault}, statuses, params)."""
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import jax.numpy as jnp
    import numpy as np

    import sphere_md as sm

    dtype = jnp.float32 if args.float32 else jnp.float64
    base = sm.Params(radius=args.radius)
    steps = int(round(args.duration / args.dt / args.record_every)) * args.record_every
    state = sm.random_state(base, args.n, seed=args.seed, speed=args.speed, zero_momentum=args.zero_momentum,
                            dtype=dtype)
    n_records = steps // args.record_every + 1
    time_axis = np.arange(n_records) * args.record_every * args.dt
    out, statuses, seconds = {}, {}, {}
    for name in args.variants:
        integrator, ablation = split_variant(name)
        params = base.replace(ablation=ablation).astype(dtype)
        started = time.perf_counter()
        result = sm.simulate(params, state, steps=steps, dt=args.dt, record_every=args.record_every,
                             integrator=integrator)
        seconds[name] = time.perf_counter() - started
        statuses[name] = result.status
        series = {}
        for key in SERIES:
            values = np.full(n_records, np.nan)
            got = np.asarray(result.series[key], dtype=np.float64)
            values[: got.shape[0]] = got
            series[key] = values
        out[name] = series
        print(f"{name:26s} {result.status:10s} {seconds[name]:7.1f} s", flush=True)
    return time_axis, out, statuses, seconds, base


def to_dataset(args, time_axis, runs, statuses, seconds, params):
    import numpy as np
    import xarray as xr

    from sphere_md.io import attr_value, library_versions, params_attrs

    names = list(runs)

    def stack(key):
        return np.stack([runs[v][key] for v in names])

    e = stack("total_energy")
    w = stack("dissipated_energy") - stack("injected_energy")
    data = {key: (("variant", "time"), stack(key)) for key in SERIES if key != "max_pair_power"}
    data["max_pair_dissipative_power"] = (("variant", "time"), stack("max_pair_power"))
    data["audit_residual"] = (("variant", "time"), e + w - e[:, :1])
    data["mechanical_energy_change"] = (("variant", "time"), e - e[:, :1])
    data["integrator"] = ("variant", [split_variant(v)[0] for v in names])
    data["ablation"] = ("variant", [split_variant(v)[1] for v in names])
    data["status"] = ("variant", [statuses[v] for v in names])
    data["wall_time_s"] = ("variant", [seconds[v] for v in names])
    ds = xr.Dataset(data, coords={"variant": names, "time": time_axis})
    units = {"audit_residual": "m g d", "mechanical_energy_change": "m g d", "time": "sqrt(d / g)"}
    for key in ("kinetic_energy", "potential_energy", "total_energy", "dissipated_energy", "injected_energy",
                "kinetic_energy_rotation"):
        units[key] = "m g d"
    for key, unit in units.items():
        ds[key].attrs["units"] = unit
    ds["audit_residual"].attrs["long_name"] = "E(t) + W(t) - E(0): energy-audit residual (W = dissipated - injected)"
    ds["mechanical_energy_change"].attrs["long_name"] = "E(t) - E(0), E = KE + PE (never > 0 for a correct model)"
    attrs = {**params_attrs(params), **library_versions(), "n": args.n, "dt": args.dt, "duration": args.duration,
             "record_every": args.record_every, "seed": args.seed, "speed": args.speed,
             "zero_momentum": int(args.zero_momentum), "x64": int(not args.float32),
             "experiment": "integrators_and_ablations"}
    attrs.pop("ablation")
    ds.attrs = {k: attr_value(v) for k, v in attrs.items()}
    return ds


def summary_table(ds):
    """One line per variant: KE(0), max KE and when, late-time KE (last 20 %), its trend, E - E0, audit.

    ``/(KE0+W)`` is the audit residual in units of the core issue's bound KE(0) + W(end) (must be <= 1e-3);
    ``max Ppair`` is the largest per-pair dissipative power seen at the records (> 0: positive work).
    """
    import numpy as np

    t = ds.time.values
    late = t >= 0.8 * t[-1]
    mid = (t >= 0.6 * t[-1]) & (t < 0.8 * t[-1])
    lines = [f"{'variant':26s} {'KE(0)':>8s} {'max KE':>8s} {'t(max)':>7s} {'KE late':>8s} {'KE mid':>8s} "
             f"{'KErot late':>10s} {'E-E0 end':>9s} {'max|E+W-E0|':>11s} {'/(KE0+W)':>9s} {'W end':>8s} "
             f"{'max Ppair':>10s}"]
    for v in ds.variant.values:
        s = ds.sel(variant=v)
        ke = s.kinetic_energy.values
        k = int(np.nanargmax(ke))
        lines.append(
            f"{v:26s} {ke[0]:8.2f} {ke[k]:8.2f} {t[k]:7.2f} {np.nanmean(ke[late]):8.3f} {np.nanmean(ke[mid]):8.3f} "
            f"{np.nanmean(s.kinetic_energy_rotation.values[late]):10.3f} "
            f"{s.mechanical_energy_change.values[-1]:9.2f} {np.nanmax(np.abs(s.audit_residual.values)):11.3e} "
            f"{np.nanmax(np.abs(s.audit_residual.values)) / (ke[0] + np.nanmax(s.dissipated_energy.values)):9.2e} "
            f"{s.dissipated_energy.values[-1]:8.2f} {np.nanmax(s.max_pair_dissipative_power.values):10.2e}")
    return "\n".join(lines)


def figure(ds, path):
    """Four panels, one line per variant: KE(t) (log), KE - KE_rot, the audit residual E + W - E0, E(t) - E(0)."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(14, 9.5), constrained_layout=True)
    styles = {"verlet": "-", "gear": "--"}
    colors = {"none": "C0", "no-connection": "C3", "frame-difference": "C2"}
    for v in ds.variant.values:
        s = ds.sel(variant=v)
        integ, abl = split_variant(str(v))
        label = f"{integ}, {'correct' if abl == 'none' else abl}"
        # The correct schemes on top: at R = 10 the frame-difference curves nearly cover them.
        kw = dict(ls=styles[integ], color=colors[abl], lw=1.5, label=label, zorder=3 if abl == "none" else 2)
        axes[0, 0].plot(ds.time, s.kinetic_energy, **kw)
        axes[0, 1].plot(ds.time, s.kinetic_energy - s.kinetic_energy_rotation, **kw)
        axes[1, 0].plot(ds.time, s.audit_residual, **kw)
        axes[1, 1].plot(ds.time, s.mechanical_energy_change, **kw)
    axes[0, 0].set_yscale("log")
    axes[0, 0].set_ylabel("total kinetic energy KE [m g d]")
    axes[0, 0].set_title("(a) kinetic energy (the paper's Figs. 2-3 plot this)")
    axes[0, 1].set_yscale("log")
    axes[0, 1].set_ylabel("KE - KE_rot [m g d]")
    axes[0, 1].set_title("(b) KE not carried by a rigid rotation about z, KE_rot = L_z^2 / (2 I_z)")
    residual = np.abs(ds.audit_residual.values)
    positive = residual[np.isfinite(residual) & (residual > 0)]
    # Linear within 1e-3 of the largest residual: the correct schemes' small residuals stay visible.
    axes[1, 0].set_yscale("symlog", linthresh=1e-3 * float(positive.max()) if positive.size else 1e-6)
    axes[1, 0].set_ylabel("E(t) + W(t) - E(0) [m g d]")
    axes[1, 0].set_title("(c) energy-audit residual (W = work of the dissipative forces)")
    axes[1, 1].set_ylabel("E(t) - E(0), E = KE + PE [m g d]")
    axes[1, 1].set_title("(d) mechanical energy change (never > 0 in a correct model)")
    axes[1, 1].axhline(0.0, color="k", lw=0.6)
    for ax in axes.flat:
        ax.set_xlabel("time t [sqrt(d/g)]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=9, title="integrator, law")
    a = ds.attrs
    fig.suptitle(f"R = {float(a['radius']):g} d, N = {a['n']}, dt = {float(a['dt']):g}, seed {a['seed']}, "
                 f"model defaults ({'float64' if a['x64'] else 'float32'})")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    args = parse(argv)
    os.makedirs(args.out, exist_ok=True)
    from sphere_md.io import write_netcdf

    data_path = os.path.join(args.out, "integrators_and_ablations.nc")
    if args.replot:
        import xarray as xr

        ds = xr.load_dataset(data_path)
    else:
        time_axis, runs, statuses, seconds, params = run_variants(args)
        ds = to_dataset(args, time_axis, runs, statuses, seconds, params)
        write_netcdf(ds, data_path)
    figure(ds, os.path.join(args.out, "integrators_and_ablations.png"))
    table = summary_table(ds)
    a = ds.attrs
    header = (f"R = {float(a['radius']):g}, N = {a['n']}, dt = {a['dt']:g}, duration = {a['duration']:g}, "
              f"seed = {a['seed']}, {'float64' if a['x64'] else 'float32'}\n")
    with open(os.path.join(args.out, "summary.txt"), "w") as f:
        f.write(header + table + "\n")
    print(header + table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
