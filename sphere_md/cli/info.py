"""``sphere-md info FILE``: a short human summary of any file this tool wrote."""

from __future__ import annotations

import numpy as np


def add_parser(sub):
    p = sub.add_parser("info", help="summarise a file written by sphere-md",
                       description="Print dims, parameters, status and final energies of a sphere-md file.")
    p.add_argument("file", help="a netCDF file written by sphere-md")
    p.set_defaults(func=info_command)
    return p


def summarise(ds) -> str:
    lines = []
    kind = ds.attrs.get("kind", "run")
    lines.append(f"{kind} file, status: {ds.attrs.get('status', 'unknown')}, sphere_md {ds.attrs.get('sphere_md_version')}")
    lines.append("dims: " + ", ".join(f"{k} = {v}" for k, v in ds.sizes.items()))
    keys = ("radius", "n", "latitude", "band_width", "flat", "k_n", "gamma_n", "gamma_s", "mu", "wall_restitution",
            "gravity", "integrator", "clamp_normal", "ablation", "dt", "steps", "seed", "x64")
    params = [f"{k} = {ds.attrs[k]}" for k in keys if k in ds.attrs]
    lines.append("parameters: " + ", ".join(params))
    for name in ("kinetic_energy", "potential_energy", "total_energy", "dissipated_energy", "angular_momentum_z"):
        if name in ds and "time" in ds[name].dims:
            series = ds[name]
            first = float(np.nanmean(series.isel(time=0).values))
            last = float(np.nanmean(series.isel(time=-1).values))
            mean = " (mean over members)" if series.ndim > 1 else ""
            lines.append(f"{name}: {first:.6g} at t = {float(ds.time[0]):g} -> {last:.6g} at t = "
                         f"{float(ds.time[-1]):g}{mean}")
    for name in ("objective",):
        if name in ds:
            lines.append(f"{name}: {float(ds[name].values.mean()):.6g}")
    return "\n".join(lines)


def info_command(args) -> int:
    from sphere_md.io import open_sphere_md

    print(summarise(open_sphere_md(args.file)))
    return 0
