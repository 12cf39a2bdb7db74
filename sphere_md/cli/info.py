"""``sphere-md info FILE``: a short human summary of any file this tool wrote.

Run files: status, dims, parameters, first -> last value of the energies.  Sweep files: the grid, how many
members completed or failed (and the first failures), the shared parameters, and a radius x n table of the
final kinetic energy (mean and standard error over replicas).  Running or interrupted files also say how
far they got and how to resume them.  Checkpoint variables are not listed.
"""

from __future__ import annotations

import numpy as np

from sphere_md.io import open_sphere_md

PARAMETER_KEYS = ("radius", "n", "latitude", "band_width", "flat", "surface", "k_n", "gamma_n", "gamma_s", "mu",
                  "wall_restitution", "gravity", "drive_amplitude", "drive_frequency", "integrator", "clamp_normal",
                  "contact_law", "ablation", "dt", "steps", "record_every", "seed", "speed", "zero_momentum", "x64")


def add_parser(sub):
    p = sub.add_parser("info", help="summarise a file written by sphere-md",
                       description="Print dims, parameters, status and final energies of a sphere-md file.")
    p.add_argument("file", help="a netCDF file written by sphere-md")
    p.set_defaults(func=info_command)
    return p


def _dims(ds) -> str:
    return ", ".join(f"{k} = {v}" for k, v in ds.sizes.items() if not str(k).startswith("checkpoint_"))


def _parameters(ds) -> str:
    return "parameters: " + ", ".join(f"{k} = {ds.attrs[k]}" for k in PARAMETER_KEYS if k in ds.attrs)


def _progress(ds, kind: str, path: str | None) -> list[str]:
    status = str(ds.attrs.get("status", ""))
    if status not in ("running", "interrupted") or "time" not in ds.sizes:
        return []
    done = (ds.sizes["time"] - 1) * int(ds.attrs.get("record_every", 1))
    line = f"progress: step {done} of {ds.attrs.get('steps', '?')} (t = {float(ds.time[-1]):g})"
    if any(str(v).startswith("checkpoint_") for v in ds.variables):
        line += f"; continue with: sphere-md {kind} --resume {path or 'FILE'}"
    return [line]


def _run_summary(ds) -> list[str]:
    lines = []
    names = ("kinetic_energy", "potential_energy", "total_energy", "dissipated_energy", "angular_momentum_z")
    if str(ds.attrs.get("ablation", "none")) != "none":
        names += ("injected_energy", "ablation_energy")   # what the ablation put in (sphere_md.ablations)
    for name in names:
        if name in ds and "time" in ds[name].dims and ds.sizes["time"]:
            series = ds[name]
            first = float(np.nanmean(series.isel(time=0).values))
            last = float(np.nanmean(series.isel(time=-1).values))
            mean = " (mean over members)" if series.ndim > 1 else ""
            lines.append(f"{name}: {first:.6g} at t = {float(ds.time[0]):g} -> {last:.6g} at t = "
                         f"{float(ds.time[-1]):g}{mean}")
    return lines


def _sweep_summary(ds) -> list[str]:
    radii = ds.radius.values
    ns = ds["n"].values
    replicas = ds.sizes.get("replica", 1)
    members = len(radii) * len(ns) * replicas
    lines = [f"grid: {len(radii)} radii ({', '.join(f'{r:g}' for r in radii)}) x {len(ns)} n "
             f"({', '.join(str(n) for n in ns)}) x {replicas} replicas = {members} members, "
             f"{ds.sizes.get('time', 0)} records each, disks padded to {ds.sizes.get('particle', '?')}"]
    if "latitude" in ds and "radius" in ds["latitude"].dims:
        lines.append(f"band width {ds.attrs.get('band_width')} d: latitude per radius "
                     + ", ".join(f"{v:.4g}" for v in ds["latitude"].values) + " deg")
    if "member_status" in ds:
        status = np.asarray(ds["member_status"].values).astype(str).ravel()
        failed = [i for i, s in enumerate(status) if s.startswith("failed")]
        counts = {s: int(np.sum(status == s)) for s in ("complete", "running")}
        parts = [f"{v} {k}" for k, v in counts.items() if v] + ([f"{len(failed)} failed"] if failed else [])
        lines.append("members: " + ", ".join(parts))
        shape = ds["member_status"].shape
        for i in failed[:3]:
            ir, i_n, rep = np.unravel_index(i, shape)
            lines.append(f"  radius {radii[ir]:g}, n {ns[i_n]}, replica {rep}: {status[i]}")
        if len(failed) > 3:
            lines.append(f"  ... and {len(failed) - 3} more (see member_status)")
    if "kinetic_energy" in ds and ds.sizes.get("time", 0):
        last = ds["kinetic_energy"].isel(time=-1).values  # (radius, n, replica)
        lines.append(f"final kinetic_energy at t = {float(ds.time[-1]):g} (mean +- stderr over replicas):")
        width = 20
        lines.append("  " + "radius \\ n".ljust(10) + "".join(str(n).rjust(width) for n in ns))
        for ir, r in enumerate(radii):
            cells = []
            for i_n in range(len(ns)):
                values = last[ir, i_n][np.isfinite(last[ir, i_n])]
                if values.size == 0:
                    cells.append("failed".rjust(width))
                    continue
                err = values.std(ddof=1) / np.sqrt(values.size) if values.size > 1 else 0.0
                cells.append((f"{values.mean():.4g} +- {err:.2g}" if values.size > 1 else f"{values.mean():.4g}")
                             .rjust(width))
            lines.append("  " + f"{r:g}".ljust(10) + "".join(cells))
    return lines


def summarise(ds, path: str | None = None) -> str:
    kind = ds.attrs.get("kind", "run")
    lines = [f"{kind} file, status: {ds.attrs.get('status', 'unknown')}, sphere_md {ds.attrs.get('sphere_md_version')}"]
    lines += _progress(ds, kind, path)
    lines.append("dims: " + _dims(ds))
    lines.append(_parameters(ds))
    if kind == "sweep":
        lines += _sweep_summary(ds)
    else:
        lines += _run_summary(ds)
    for name in ("objective",):
        if name in ds:
            lines.append(f"{name}: {float(ds[name].values.mean()):.6g}")
    if "wall_time_s" in ds.attrs:
        lines.append(f"wall time: {float(ds.attrs['wall_time_s']):.1f} s")
    return "\n".join(lines)


def info_command(args) -> int:
    print(summarise(open_sphere_md(args.file), args.file))
    return 0
