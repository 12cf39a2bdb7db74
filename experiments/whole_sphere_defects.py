"""Topological defects of a relaxed packing of unit disks on a whole sphere (sphere_md.defects).

    python experiments/whole_sphere_defects.py [--out docs/results/defects] [--radius 8] [--n N] [--seed 0]

N unit disks (diameter d = 1) are dropped uniformly on the whole sphere of radius R [d] (theta = arccos u,
u uniform in [-1, 1]; phi uniform) and separated by the package's placement relaxation (sphere_md.initial's FIRE
minimisation of the soft-core overlap, on the band |theta - pi/2| <= pi/2, i.e. the whole sphere) until every
geodesic pair distance R arccos(n_i . n_j) is at least d.  The default N is the smallest with area fraction
N pi d^2 / 4 / (4 pi R^2) >= 0.8 (820 at R = 8).  The Delaunay coordination z_i of each centre gives the five-
and seven-folds, the greedy 5-7 matching gives the dislocations, and sum (6 - z_i) = 12 (Euler) is checked.

Writes OUT/defects.nc (centres x, y, z [d] and coordination per particle; attrs radius, n, area_fraction, n5, n7,
dislocations, total_charge) and OUT/defects.png (orthographic views of the two hemispheres, centres coloured by
coordination, dislocation pairs joined by a line), each through a temporary file renamed into place.
Runs in a few seconds on one CPU core.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
os.environ.setdefault("JAX_PLATFORMS", "cpu")  # sphere_md.initial imports jax; nothing here runs on a device

import numpy as np  # noqa: E402

COLOURS = {5: "red", 6: "lightgrey", 7: "blue"}  # any other coordination: black


def default_n(radius: float, area_fraction: float = 0.8) -> int:
    """Smallest N of unit disks with N pi / 4 / (4 pi R^2) = N / (16 R^2) >= area_fraction."""
    return math.ceil(area_fraction * 16 * radius**2 - 1e-9)


def relaxed_packing(radius: float, n: int, seed: int) -> np.ndarray:
    """Centres (n, 3) [d] of n unit disks on the whole sphere of radius ``radius`` [d], all pairs >= 1 apart: the
    placement of ``sphere-md run --surface sphere-full`` (uniform draw, FIRE relaxation of the overlaps)."""
    import jax

    jax.config.update("jax_enable_x64", True)   # the placement's float64 positions, kept as they are
    import sphere_md as sm

    params = sm.Params(surface_name="sphere-full", radius=radius)
    state = sm.random_state(params, n=n, seed=seed, dtype=np.float64)
    theta, phi = np.asarray(state.theta), np.asarray(state.phi)
    return radius * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def _replace_via_temp(path: str, write):
    """write(tmp) into a temporary file next to ``path``, then os.replace it over ``path``."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-" + os.path.basename(path) + "-", suffix=os.path.splitext(path)[1],
                               dir=folder)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_netcdf(path: str, x: np.ndarray, z: np.ndarray, attrs: dict):
    import xarray as xr

    ds = xr.Dataset(
        {"x": ("particle", x[:, 0]), "y": ("particle", x[:, 1]), "z": ("particle", x[:, 2]),
         "coordination": ("particle", z.astype(np.int32))},
        coords={"particle": np.arange(x.shape[0])}, attrs=attrs)
    for name in ("x", "y", "z"):
        ds[name].attrs.update(units="d", long_name=f"{name} of the disk centre (sphere centred at the origin)")
    ds["coordination"].attrs.update(units="1", long_name="number of Delaunay neighbours")
    _replace_via_temp(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4"))


def plot(path: str, x: np.ndarray, z: np.ndarray, pairs: np.ndarray, radius: float, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = np.array([COLOURS.get(int(k), "black") for k in z])
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.8))
    # orthographic views from +z (north: screen (x, y)) and from -z (south: screen (-x, y), seen from below)
    for ax, sign, name in ((axes[0], 1.0, "north (z > 0, seen from +z)"), (axes[1], -1.0, "south (z < 0, seen from -z)")):
        front = sign * x[:, 2] >= 0
        sx, sy = sign * x[:, 0], x[:, 1]
        ax.add_patch(plt.Circle((0, 0), radius, fill=False, color="0.5", lw=0.8))
        for a, b in pairs:
            if sign * (x[a, 2] + x[b, 2]) >= 0:
                ax.plot([sx[a], sx[b]], [sy[a], sy[b]], color="k", lw=1.5, zorder=4)
        order = np.flatnonzero(front)
        order = order[np.argsort(z[order] == 6, kind="stable")[::-1]]  # six-folds first, defects drawn on top
        # points of diameter ~0.6 d at the view's scale (the axes span 2.2 R over ~4.3 in), so the links show
        size = (0.6 * 72 * 4.3 / (2.2 * radius)) ** 2
        ax.scatter(sx[order], sy[order], s=size, c=colours[order], edgecolors="0.3", linewidths=0.3, zorder=3)
        ax.set_xlim(-1.1 * radius, 1.1 * radius)
        ax.set_ylim(-1.1 * radius, 1.1 * radius)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(name, fontsize=10)
    handles = [plt.Line2D([], [], ls="", marker="o", color=c, markeredgecolor="0.3", label=f"z = {k}")
               for k, c in COLOURS.items()]
    handles += [plt.Line2D([], [], ls="", marker="o", color="black", label="other z"),
                plt.Line2D([], [], color="k", label="5-7 dislocation")]
    fig.legend(handles=handles, loc="lower center", ncol=5, frameon=False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    _replace_via_temp(path, lambda tmp: fig.savefig(tmp, dpi=130, format="png"))
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="docs/results/defects", help="output folder (created if missing)")
    parser.add_argument("--radius", type=float, default=8.0, help="sphere radius R [d]")
    parser.add_argument("--n", type=int, default=None, help="number of unit disks (default: area fraction 0.8)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from sphere_md import defects

    radius = args.radius
    n = default_n(radius) if args.n is None else args.n
    fraction = n * math.pi / 4 / (4 * math.pi * radius**2)
    t0 = time.perf_counter()
    x = relaxed_packing(radius, n, args.seed)
    t_relax = time.perf_counter() - t0
    u = x / radius
    i, j = np.triu_indices(n, 1)
    s_min = float(np.min(radius * np.arccos(np.clip(np.sum(u[i] * u[j], axis=1), -1.0, 1.0))))

    z = defects.coordination(x)
    charge = defects.total_charge(x)
    dis = defects.excess_dislocations(x)
    n_other = int(np.sum((z < 5) | (z > 7)))
    attrs = {"radius": radius, "n": n, "area_fraction": fraction, "n5": dis["n5"], "n7": dis["n7"],
             "dislocations": dis["dislocations"], "total_charge": charge, "isolated_5": dis["isolated_5"],
             "isolated_7": dis["isolated_7"], "n_other": n_other, "seed": args.seed, "min_pair_distance": s_min,
             "description": "relaxed unit disks on a whole sphere (sphere_md.initial._relax); Delaunay "
                            "coordination from the convex hull (sphere_md.defects); x, y, z in d"}
    os.makedirs(args.out, exist_ok=True)
    write_netcdf(os.path.join(args.out, "defects.nc"), x, z, attrs)
    title = (f"N = {n} unit disks on R = {radius:g} (area fraction {fraction:.3f}, seed {args.seed}): "
             f"{dis['n5']} five-folds, {dis['n7']} seven-folds, {n_other} other;\n"
             f"{dis['dislocations']} 5-7 dislocations, {dis['isolated_5']} isolated 5, {dis['isolated_7']} "
             f"isolated 7; total charge {charge}")
    plot(os.path.join(args.out, "defects.png"), x, z, dis["pairs"], radius, title)
    print(f"R = {radius:g} d, N = {n}, area fraction {fraction:.4f}, relaxation {t_relax:.2f} s, "
          f"min pair distance {s_min:.6f} d")
    print(f"coordination counts {dict(zip(*(a.tolist() for a in np.unique(z, return_counts=True)), strict=True))}; "
          f"defect fraction (z != 6) {np.mean(z != 6):.3f}")
    print(f"n5 = {dis['n5']}, n7 = {dis['n7']}, other = {n_other}, dislocations = {dis['dislocations']}, "
          f"isolated_5 = {dis['isolated_5']}, isolated_7 = {dis['isolated_7']}, total charge = {charge}")
    print(f"wrote {os.path.join(args.out, 'defects.nc')} and defects.png in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
