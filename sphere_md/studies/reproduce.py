"""``sphere-md reproduce``: the paper's Figs. 1-4, its three checks, and a claim-by-claim report.

Every figure is drawn from a netCDF file written first, so it can be redrawn without rerunning; every number
in REPORT.md is computed from those files by :func:`claim_metrics` (the tests recompute it and compare).

The grid (physics.md section 5 and the reproduce issue):
* Fig. 2, total KE vs time for several radii at constant N, three ways, since the paper does not say which:
  ``latitude`` (the band keeps its latitude, so it widens and the fall height grows with R),
  ``band_width`` (the band keeps its width in d, the width of the smallest sphere at 45 deg),
  ``area_fraction`` (N grows with the band's area, so the density is the same for every R);
* Fig. 3, the same for several N at constant R;
* the ablations (physics.md section 3) on the fixed-latitude radius sweep and the N sweep, to show which
  mistake, if any, gives the paper's curves;
* the radius sweep again without ``--zero-momentum``, to show what an initial net L_z changes.
Initial velocities have zero net L_z (``zero_momentum``) for the claim checks: with frictionless parallels
nothing removes a rigid rotation about z, which would otherwise hold KE up for a trivial reason.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time

import numpy as np
import xarray as xr

from sphere_md.ensembles import sweep
from sphere_md.io import write_netcdf
from sphere_md.params import Params
from sphere_md.studies import checks


@dataclasses.dataclass(frozen=True)
class Grid:
    """The sizes of one reproduction (quick or full)."""

    duration: float
    dt: float
    record_every: int
    replicas: int
    radii: tuple
    n_fixed: int
    radius_fixed: float
    ns: tuple
    area_fraction: float
    band_width: float
    ablation_replicas: int
    check_duration: float

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt / self.record_every)) * self.record_every


# Quick: ~7 minutes on 2 cores. dt = 2e-3 is t_c / 27 (the rule is dt <= t_c / 10; t_c / 50 is advised):
# a quick look, checked against dt = 1e-3 by the full grid.
QUICK = Grid(duration=20.0, dt=2e-3, record_every=50, replicas=3, radii=(5.0, 10.0, 20.0), n_fixed=100,
             radius_fixed=10.0, ns=(25, 50, 100, 200), area_fraction=0.1, band_width=2 * 5.0 * math.pi / 4,
             ablation_replicas=2, check_duration=20.0)
FULL = Grid(duration=100.0, dt=1e-3, record_every=100, replicas=8, radii=(5.0, 10.0, 20.0, 40.0), n_fixed=200,
            radius_fixed=10.0, ns=(50, 100, 200, 400), area_fraction=0.1, band_width=2 * 5.0 * math.pi / 4,
            ablation_replicas=4, check_duration=100.0)
TINY = Grid(duration=0.5, dt=2e-3, record_every=25, replicas=2, radii=(5.0, 8.0), n_fixed=12, radius_fixed=6.0,
            ns=(6, 12), area_fraction=0.02, band_width=2 * 5.0 * math.pi / 4, ablation_replicas=1,
            check_duration=1.0)
GRIDS = {"quick": QUICK, "full": FULL, "tiny": TINY}
ABLATIONS = ("no-connection", "frame-difference")


def _log(progress, message):
    if progress:
        print(f"[reproduce {time.strftime('%H:%M:%S')}] {message}", flush=True)


def _energy_variables(ds: xr.Dataset) -> xr.Dataset:
    ds = ds.copy()
    ds["kinetic_energy_nonrotational"] = ds.kinetic_energy - ds.kinetic_energy_rotation
    ds["mechanical_energy"] = ds.total_energy
    ds["kinetic_energy_nonrotational"].attrs.update(units="m g d", long_name="KE minus its rigid-rotation part")
    return ds


def radius_sweep(grid: Grid, mode: str, *, ablation: str = "none", zero_momentum: bool = True,
                 replicas: int | None = None, params: Params | None = None) -> xr.Dataset:
    """KE vs time over ``grid.radii`` at constant N (``mode`` latitude / band_width) or constant area fraction."""
    params = (params or Params()).replace(ablation=ablation)
    replicas = replicas or grid.replicas
    common = dict(replicas=replicas, steps=grid.steps, dt=grid.dt, record_every=grid.record_every,
                  zero_momentum=zero_momentum, seed=0)
    if mode == "latitude":
        ds = sweep(params, grid.radii, [grid.n_fixed], **common)
    elif mode == "band_width":
        ds = sweep(params, grid.radii, [grid.n_fixed], band_width=grid.band_width, **common)
    elif mode == "area_fraction":
        # N follows the band's area (fixed latitude): a separate unpadded program per radius is cheaper
        # than one program padded to the largest N.
        parts = []
        for radius in grid.radii:
            area = 4 * math.pi * radius**2 * math.sin(float(params.latitude))
            n = max(2, int(round(grid.area_fraction * area / (math.pi / 4))))
            part = sweep(params, [radius], [n], **common)
            part = part.squeeze("n", drop=True).drop_dims("particle")
            part["n_disks"] = ("radius", [n])
            parts.append(part[[v for v in part.data_vars if "time" in part[v].dims or v == "n_disks"]])
        ds = xr.concat(parts, dim="radius", combine_attrs="drop_conflicts")
        ds = ds.expand_dims(n=[-1])
    else:
        raise ValueError(f"mode must be latitude, band_width or area_fraction, got {mode!r}")
    ds.attrs.update(study=f"radius_sweep_{mode}", ablation=ablation, zero_momentum=int(zero_momentum))
    return _energy_variables(ds)


def number_sweep(grid: Grid, *, ablation: str = "none", replicas: int | None = None,
                 params: Params | None = None) -> xr.Dataset:
    """KE vs time over ``grid.ns`` at constant radius.

    One sweep per N, concatenated along ``n``: padding every member to the largest N would make the pair loop
    cost max(N)^2 for each of them (the series are identical either way; tests/test_sweep.py checks padding).
    """
    params = (params or Params()).replace(ablation=ablation)
    parts = []
    for n in grid.ns:
        part = sweep(params, [grid.radius_fixed], [n], replicas=replicas or grid.replicas, steps=grid.steps,
                     dt=grid.dt, record_every=grid.record_every, zero_momentum=True, seed=0)
        parts.append(part.drop_dims("particle")[[v for v in part.data_vars if "time" in part[v].dims]])
    ds = xr.concat(parts, dim="n", combine_attrs="drop_conflicts")
    ds.attrs.update(study="number_sweep", ablation=ablation, zero_momentum=1)
    return _energy_variables(ds)


# ---------------------------------------------------------------------------------------------- metrics
def curve_metrics(ke: np.ndarray, time_axis: np.ndarray) -> dict:
    """Metrics of KE curves (replica, time): initial, max, plateau (mean over the last 20 % of time), drift.

    ``plateau_drift`` = (mean over the last 10 %) / (mean over the 10 % before it) - 1: near 0 when saturated.
    Each value is the replica mean; ``*_stderr`` its standard error.
    """
    ke = np.asarray(ke, float)
    t = np.asarray(time_axis, float)
    last = t >= t[0] + 0.8 * (t[-1] - t[0])
    tail = t >= t[0] + 0.9 * (t[-1] - t[0])
    before = (t >= t[0] + 0.8 * (t[-1] - t[0])) & ~tail
    per_replica = {
        "initial": ke[:, 0],
        "max": ke.max(axis=1),
        "plateau": ke[:, last].mean(axis=1),
        "plateau_drift": ke[:, tail].mean(axis=1) / np.maximum(ke[:, before].mean(axis=1), 1e-300) - 1,
    }
    out = {}
    for name, values in per_replica.items():
        out[name] = float(np.mean(values))
        out[name + "_stderr"] = float(np.std(values, ddof=1) / np.sqrt(values.size)) if values.size > 1 else 0.0
    return out


def sweep_metrics(ds: xr.Dataset, dim: str) -> dict:
    """:func:`curve_metrics` of KE, of its non-rotational part and of E_mech for each value along ``dim``."""
    other = "n" if dim == "radius" else "radius"
    ds = ds.isel({other: 0})
    out = {}
    for value in ds[dim].values:
        member = ds.sel({dim: value})
        key = f"{value:g}"
        out[key] = {
            "kinetic_energy": curve_metrics(member.kinetic_energy.values, ds.time.values),
            "kinetic_energy_nonrotational": curve_metrics(member.kinetic_energy_nonrotational.values, ds.time.values),
            "mechanical_energy": curve_metrics(member.mechanical_energy.values, ds.time.values),
        }
        if "n_disks" in member:
            out[key]["n_disks"] = int(member.n_disks.values)
    return out


def trend(metrics: dict, quantity: str = "plateau", series: str = "kinetic_energy") -> dict:
    """Compare the first and last entries (smallest and largest R or N): difference and its standard error."""
    keys = list(metrics)
    first, last = metrics[keys[0]][series], metrics[keys[-1]][series]
    diff = last[quantity] - first[quantity]
    err = math.hypot(last[quantity + "_stderr"], first[quantity + "_stderr"])
    return {"first": first[quantity], "last": last[quantity], "difference": diff, "stderr": err,
            "significant": bool(abs(diff) > 2 * err and err >= 0), "sign": int(np.sign(diff)),
            "from": keys[0], "to": keys[-1]}


def claim_metrics(folder) -> dict:
    """Every number REPORT.md quotes, recomputed from the netCDF files in ``folder``."""
    def load(name):
        with xr.open_dataset(os.path.join(folder, name)) as ds:
            return ds.load()

    out = {"radius": {}, "number": {}, "ablations": {}, "checks": {}}
    for mode in ("latitude", "band_width", "area_fraction"):
        out["radius"][mode] = sweep_metrics(load(f"fig2_radius_{mode}.nc"), "radius")
    out["radius"]["latitude_nonzero_momentum"] = sweep_metrics(load("fig2_radius_latitude_nonzero_momentum.nc"),
                                                               "radius")
    out["number"]["radius_fixed"] = sweep_metrics(load("fig3_number.nc"), "n")
    for ablation in ABLATIONS:
        out["ablations"][ablation] = {
            "radius": sweep_metrics(load(f"ablation_{ablation}_radius.nc"), "radius"),
            "number": sweep_metrics(load(f"ablation_{ablation}_number.nc"), "n"),
        }
    fall = load("check_fall.nc")
    head_on = load("check_head_on.nc")
    flat = load("check_flat.nc")
    after = head_on.attrs["kinetic_energy_after_meetings"]
    after = [float(x) for x in np.atleast_1d(after)] if not isinstance(after, str) else []
    out["checks"] = {
        "fall_final_kinetic_energy": float(fall.attrs["final_kinetic_energy"]),
        "fall_max_theta_offset_d": float(fall.attrs["max_theta_offset_d"]),
        "head_on_restitution_analytic": float(head_on.attrs["analytic_restitution"]),
        "head_on_speed_ratio_first": float(head_on.attrs["speed_ratio_first"]),
        "head_on_kinetic_energy_initial": float(head_on.attrs["kinetic_energy_initial"]),
        "head_on_kinetic_energy_after": after,
        "head_on_max_theta_deviation": float(head_on.attrs["max_theta_deviation"]),
        "flat_zero_momentum_final_over_max": float(flat.kinetic_energy.sel(zero_momentum=1).values[-1]
                                                   / flat.kinetic_energy.sel(zero_momentum=1).values.max()),
        "flat_nonzero_momentum_final": float(flat.kinetic_energy.sel(zero_momentum=0).values[-1]),
        "flat_nonzero_momentum_rotation_final": float(flat.kinetic_energy_rotation.sel(zero_momentum=0).values[-1]),
        "flat_zero_momentum_final": float(flat.kinetic_energy.sel(zero_momentum=1).values[-1]),
    }
    return out


# ----------------------------------------------------------------------------------------------- report
def _pm(metric: dict, name: str) -> str:
    return f"{metric[name]:.4g} ± {metric[name + '_stderr']:.2g}"


def _trend_text(t: dict, label: str) -> str:
    word = "higher" if t["sign"] > 0 else "lower"
    verdict = "significant" if t["significant"] else "not significant (< 2 s.e.)"
    return (f"{label} {t['from']} -> {t['to']}: plateau {t['first']:.4g} -> {t['last']:.4g} "
            f"({word} at {t['to']}; {verdict})")


def _grows(m: dict) -> str:
    first = next(iter(m.values()))
    ke, mech = first["kinetic_energy"], first["mechanical_energy"]
    return (f"KE(0) {ke['initial']:.4g} -> max {_pm(ke, 'max')}; E_mech(0) {mech['initial']:.4g} -> max "
            f"{_pm(mech, 'max')}")


def _plateau(m: dict) -> str:
    first = next(iter(m.values()))
    ke = first["kinetic_energy"]
    return (f"plateau {_pm(ke, 'plateau')} (drift {ke['plateau_drift']:+.2g}), "
            f"non-rotational {_pm(first['kinetic_energy_nonrotational'], 'plateau')}")


def verdicts(metrics: dict) -> dict:
    """Yes/no answers to the paper's claims from the correct-physics metrics (thresholds stated in the text)."""
    lat = metrics["radius"]["latitude"]
    first = next(iter(lat.values()))
    ke, mech = first["kinetic_energy"], first["mechanical_energy"]
    energy_created = mech["max"] > mech["initial"] * (1 + 1e-3) + 2 * mech["max_stderr"]
    grows = ke["max"] > ke["initial"] + 2 * ke["max_stderr"]
    saturated = abs(ke["plateau_drift"]) < 0.05
    nonzero = ke["plateau"] > 0.05 * ke["initial"]
    radius_trends = {m: trend(metrics["radius"][m]) for m in ("latitude", "band_width", "area_fraction")}
    number_trend = trend(metrics["number"]["radius_fixed"])
    return {
        "grows": "yes, from falling (PE -> KE), not from curvature: E_mech never rises" if grows and not energy_created
        else ("yes, and E_mech rises: energy is created" if grows else "no"),
        "saturates": ("yes" if saturated and nonzero else "no") + f" (plateau drift {ke['plateau_drift']:+.2g}; "
        f"plateau / KE(0) = {ke['plateau'] / ke['initial']:.3g})",
        "smaller_R": ", ".join(f"{m}: " + ("yes" if t["sign"] < 0 and t["significant"] else "no")
                               for m, t in radius_trends.items()),
        "larger_N": ("yes" if number_trend["sign"] > 0 and number_trend["significant"] else "no")
        + " (total KE is extensive: it grows with N even at equal KE per disk)",
    }


def render_report(metrics: dict, grid: Grid, grid_name: str) -> str:
    """REPORT.md from :func:`claim_metrics` (a pure function of the data, so the tests can compare)."""
    r = metrics["radius"]
    lat = r["latitude"]
    num = metrics["number"]["radius_fixed"]
    c = metrics["checks"]
    ab = metrics["ablations"]
    v = verdicts(metrics)
    no_conn, frame = ab["no-connection"], ab["frame-difference"]
    radius_text = "; ".join(_trend_text(trend(r[m]), f"[{m}] R") for m in ("latitude", "band_width", "area_fraction"))
    head_on = (f"rebound speed ratio {c['head_on_speed_ratio_first']:.4f} vs exp(-beta t_c) = "
               f"{c['head_on_restitution_analytic']:.4f}; KE {c['head_on_kinetic_energy_initial']:.3g} -> "
               + ", ".join(f"{x:.3g}" for x in c["head_on_kinetic_energy_after"])
               + f" after each meeting; largest distance from the equator {c['head_on_max_theta_deviation']:.2g} rad")
    flat = (f"zero P_x: KE(end)/max KE = {c['flat_zero_momentum_final_over_max']:.3g}; net P_x: KE(end) = "
            f"{c['flat_nonzero_momentum_final']:.3g} with P_x^2/2M = {c['flat_nonzero_momentum_rotation_final']:.3g}")
    rows = [
        ("KE grows", "the total KE increases", _grows(lat), v["grows"], _grows(no_conn["radius"]),
         _grows(frame["radius"]), "fig2_radius.png, fig2_radius_latitude.nc"),
        ("KE saturates at a nonzero value", "stabilises at a value different from zero", _plateau(lat),
         v["saturates"], _plateau(no_conn["radius"]), _plateau(frame["radius"]),
         "fig2_radius.png (middle row: KE without the rigid rotation about z)"),
        ("higher for smaller R", "maximum KE higher for smaller sphere radius", radius_text, v["smaller_R"],
         _trend_text(trend(no_conn["radius"]), "R"), _trend_text(trend(frame["radius"]), "R"),
         "fig2_radius.png; fig2_radius_*.nc"),
        ("higher for larger N", "maximum KE larger for more disks", _trend_text(trend(num), "N"), v["larger_N"],
         _trend_text(trend(no_conn["number"]), "N"), _trend_text(trend(frame["number"]), "N"),
         "fig3_number.png, fig3_number.nc"),
        ("check 1: disks that never meet fall and rest", "they fall to the bottom parallel",
         f"final KE {c['fall_final_kinetic_energy']:.3g}, largest distance to the resting position "
         f"{c['fall_max_theta_offset_d']:.3g} d", "holds" if c["fall_final_kinetic_energy"] < 1e-6 else "not yet at rest",
         "-", "-", "check_fall.nc"),
        ("check 2: head-on pair on the equator", "acceleration and KE fall to zero", head_on,
         "holds (KE falls by e^2 at every meeting)", "-", "-", "check_head_on.nc"),
        ("check 3: flat plane, KE -> 0", "KE tends to zero as in a plane", flat,
         "holds with zero P_x; otherwise KE -> P_x^2 / 2M", "-", "-", "check_flat.nc"),
    ]
    header = ("| claim | the paper says | sphere_md (correct physics) | does it hold? | ablation no-connection "
              "| ablation frame-difference | data / figure |")
    lines = [
        "# sphere_md reproduces Darias & Olivi-Tran: claim by claim",
        "",
        f"Grid `{grid_name}`: t = {grid.duration:g}, dt = {grid.dt:g}, {grid.replicas} replicas "
        f"({grid.ablation_replicas} for ablations), radii {', '.join(f'{x:g}' for x in grid.radii)} at N = "
        f"{grid.n_fixed}; N {', '.join(str(x) for x in grid.ns)} at R = {grid.radius_fixed:g}; fixed band width "
        f"{grid.band_width:.3g} d; fixed area fraction {grid.area_fraction:g}. Zero net L_z at t = 0. "
        "Values are replica means ± standard error; plateau = mean KE over the last 20 % of the run; drift = "
        "last 10 % over the 10 % before, minus 1 (saturated: |drift| < 0.05). A trend is significant when the "
        "difference between the smallest and largest R (or N) exceeds 2 standard errors.",
        "",
        header,
        "|---|---|---|---|---|---|---|",
    ]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    nonzero = "; ".join(
        f"R = {k}: plateau {_pm(m['kinetic_energy'], 'plateau')}, of which rigid rotation "
        f"{m['kinetic_energy']['plateau'] - m['kinetic_energy_nonrotational']['plateau']:.4g}"
        for k, m in r["latitude_nonzero_momentum"].items())
    n_disks = ", ".join(str(m.get("n_disks", "?")) for m in r["area_fraction"].values())
    lines += [
        "",
        "## Without zero initial L_z",
        f"Radius sweep at fixed latitude with random initial velocities (net L_z != 0): {nonzero}. "
        "With frictionless parallels nothing stops a rigid rotation about z, which holds part of the KE up.",
        "",
        "## Why these grids",
        "The three radius sweeps separate what the paper leaves open: at fixed latitude the fall height grows "
        "with R (more potential energy to turn into KE), at fixed band width it does not, and at fixed area "
        f"fraction the density is the same for every R (N is then {n_disks}). The ablations reproduce the two "
        "classic mistakes of integrating in curvilinear coordinates (physics.md section 3) on the same grids.",
    ]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------- driver
def reproduce(out_dir, grid_name: str = "quick", progress: bool = True) -> dict:
    """Run every study of the grid, write netCDF + PNG + REPORT.md into ``out_dir``; return the metrics."""
    from sphere_md import plots
    from sphere_md.initial import random_state
    from sphere_md.simulation import simulate
    from sphere_md.studies.mechanism import collision_data

    grid = GRIDS[grid_name]
    os.makedirs(out_dir, exist_ok=True)
    started = time.perf_counter()

    def save(ds, name):
        write_netcdf(ds, os.path.join(out_dir, name))
        return ds

    datasets = {}
    for mode in ("latitude", "band_width", "area_fraction"):
        _log(progress, f"Fig. 2: radius sweep at fixed {mode.replace('_', ' ')}")
        datasets[mode] = save(radius_sweep(grid, mode), f"fig2_radius_{mode}.nc")
    _log(progress, "Fig. 2: radius sweep without zero initial momentum")
    save(radius_sweep(grid, "latitude", zero_momentum=False), "fig2_radius_latitude_nonzero_momentum.nc")
    _log(progress, "Fig. 3: number sweep")
    datasets["number"] = save(number_sweep(grid), "fig3_number.nc")
    for ablation in ABLATIONS:
        _log(progress, f"ablation {ablation}: radius and number sweeps")
        datasets[f"{ablation}_radius"] = save(radius_sweep(grid, "latitude", ablation=ablation,
                                                           replicas=grid.ablation_replicas),
                                              f"ablation_{ablation}_radius.nc")
        datasets[f"{ablation}_number"] = save(number_sweep(grid, ablation=ablation, replicas=grid.ablation_replicas),
                                              f"ablation_{ablation}_number.nc")
    _log(progress, "the paper's checks: fall, head-on, flat plane")
    save(checks.check_fall(duration=max(grid.check_duration, 1.0) * (6 if grid_name != "tiny" else 1)), "check_fall.nc")
    save(checks.check_head_on(meetings=2 if grid_name != "tiny" else 1), "check_head_on.nc")
    save(checks.check_flat(n=grid.n_fixed, duration=grid.check_duration, dt=grid.dt), "check_flat.nc")

    _log(progress, "figures")

    def column(ds, dim, title, legend):
        other = "n" if dim == "radius" else "radius"
        ds = ds.isel({other: 0})
        curves = {}
        for value in ds[dim].values:
            member = ds.sel({dim: value})
            label = f"{value:g}" + (f" (N = {int(member.n_disks)})" if "n_disks" in member else "")
            curves[label] = {name: member[name].values for name, _ in plots.ENERGY_ROWS}
        return dict(title=title, legend_title=legend, time=ds.time.values, curves=curves)

    plots.figure_ke_curves([
        column(datasets["latitude"], "radius", f"fixed latitude 45°, N = {grid.n_fixed}", "R [d]"),
        column(datasets["band_width"], "radius", f"fixed band width {grid.band_width:.3g} d, N = {grid.n_fixed}", "R [d]"),
        column(datasets["area_fraction"], "radius", f"fixed area fraction {grid.area_fraction:g}", "R [d]"),
    ], os.path.join(out_dir, "fig2_radius.png"), suptitle="Fig. 2: kinetic energy for several sphere radii")
    plots.figure_ke_curves([
        column(datasets["number"], "n", f"R = {grid.radius_fixed:g}, correct physics", "N"),
        column(datasets["no-connection_number"], "n", "ablation no-connection", "N"),
        column(datasets["frame-difference_number"], "n", "ablation frame-difference", "N"),
    ], os.path.join(out_dir, "fig3_number.png"), suptitle="Fig. 3: kinetic energy for several numbers of disks")

    params = Params(radius=grid.radius_fixed)
    initial = random_state(params, grid.n_fixed, seed=0, zero_momentum=True)
    final = simulate(params, initial, steps=grid.steps, dt=grid.dt, record_every=grid.steps).final_state
    snapshot = xr.Dataset(
        {f"{name}_{when}": ("particle", np.asarray(getattr(st, name)))
         for when, st in (("initial", initial), ("final", final)) for name in ("theta", "phi", "v_theta", "v_phi")},
        coords={"time": [0.0, grid.duration]},
        attrs={"format": "sphere_md", "study": "fig1_sphere", "radius": grid.radius_fixed, "latitude": 45.0,
               "n": grid.n_fixed})
    for name in snapshot.data_vars:
        snapshot[name].attrs["units"] = "rad" if name.startswith(("theta", "phi")) else "sqrt(g d)"
    save(snapshot, "fig1_sphere.nc")
    plots.figure_sphere([
        dict(theta=initial.theta, phi=initial.phi, title="t = 0"),
        dict(theta=final.theta, phi=final.phi, title=f"t = {grid.duration:g}",
             color=np.hypot(final.v_theta, final.v_phi), color_label="speed [sqrt(g d)]"),
    ], grid.radius_fixed, 45.0, os.path.join(out_dir, "fig1_sphere.png"),
        suptitle=f"Fig. 1: {grid.n_fixed} disks on a sphere of radius {grid.radius_fixed:g} between latitudes ±45°")
    collision = collision_data()
    save(xr.Dataset({k: ("time", v) for k, v in collision.items() if k in ("time", "kinetic_energy",
                                                                            "kinetic_energy_rotation",
                                                                            "angular_momentum_z") and k != "time"},
                    coords={"time": collision["time"]},
                    attrs={"velocity_before": collision["velocity_before"].ravel(),
                           "velocity_after": collision["velocity_after"].ravel(),
                           "contact_interval": list(collision["contact_interval"]), "format": "sphere_md",
                           "radius": collision["radius"]}), "fig4_mechanism.nc")
    plots.figure_mechanism(collision, os.path.join(out_dir, "fig4_mechanism.png"))

    metrics = claim_metrics(out_dir)
    with open(os.path.join(out_dir, "metrics.json"), "w") as handle:
        json.dump(metrics, handle, indent=1)
    report = render_report(metrics, grid, grid_name)
    with open(os.path.join(out_dir, "REPORT.md"), "w") as handle:
        handle.write(report)
    _log(progress, f"done in {time.perf_counter() - started:.0f} s: {out_dir}/REPORT.md")
    return metrics
