"""The per-replica table behind every verdict: one row per member, its energy series split three ways.

For each record of a member the total translational KE is split exactly into three parts
(physics.md section 6; the analysis plan in :mod:`sphere_md.studies.plan`):

* ``rotation``     L_z^2 / (2 I), I = sum m R^2 sin^2(theta): the rigid rotation about z;
* ``free``         sum over *free* disks of m |v'|^2 / 2, v' = v - Omega z x x the velocity in the frame rotating
                   with Omega = L_z / I (v'_theta = v_theta, v'_phi = v_phi - Omega R sin(theta));
* ``interacting``  the same sum over the other disks,

so that KE = rotation + free + interacting (sum m |v'|^2 / 2 = KE - L_z^2 / (2 I) exactly).  A disk is free at
a record when, over every record within +-FREE_WINDOW / 2, it touches no disk (geodesic distance below
(d_i + d_j) / 2) and no parallel (R (theta_bot - theta) or R (theta - theta_top) below d_i / 2), and its own
energy e_i = m v^2 / 2 + m g R cos(theta) is constant to FREE_TOLERANCE max(1, |e_i|): a collision between two
records changes e_i.  ``n_free`` counts the free disks.

:func:`member_table` turns the sweep Datasets of one study (written with ``trajectory=True``; parts with
different N are concatenated) into the table :mod:`sphere_md.studies.judge` reads: per member its swept
``value``, radius, N, replica, status, and the series kinetic_energy, potential_energy, dissipated_energy,
injected_energy, rotation, free, interacting, n_free over the record times (energies in m g d).
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from scipy.ndimage import maximum_filter1d, minimum_filter1d
from scipy.spatial import cKDTree

from sphere_md.io import library_versions, write_netcdf
from sphere_md.studies import plan

SPLIT = ("rotation", "free", "interacting", "n_free")
# Bumped whenever the split or the table layout changes: tables are then rebuilt from the raw sweeps (not rerun).
TABLE_FORMAT = 1
TABLE_SERIES = ("kinetic_energy", "potential_energy", "dissipated_energy", "injected_energy") + SPLIT


def _unit(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def contacts_per_record(theta, phi, diameter, radius, latitude):
    """(time, particle) bool: the disk touches another disk or a parallel at that record (geodesic distances)."""
    theta, phi = np.asarray(theta, np.float64), np.asarray(phi, np.float64)
    diameter = np.asarray(diameter, np.float64)
    radius = float(radius)
    theta_top, theta_bot = np.pi / 2 - float(latitude), np.pi / 2 + float(latitude)
    touching = (radius * (theta_bot - theta) < diameter / 2) | (radius * (theta - theta_top) < diameter / 2)
    # chord of the largest contact distance: pairs of the tree, then the exact geodesic test
    reach = 2 * radius * np.sin(min(diameter.max() / (2 * radius), np.pi / 2))
    normals = _unit(theta, phi)   # (time, particle, 3), once for every record
    for k in range(theta.shape[0]):
        if not (np.all(np.isfinite(theta[k])) and np.all(np.isfinite(phi[k]))):
            touching[k] = True   # a member stopped by a guard records NaN from its fault on: nothing is free there
            continue
        n = normals[k]
        pairs = cKDTree(radius * n).query_pairs(reach * (1 + 1e-9), output_type="ndarray")
        if pairs.size == 0:
            continue
        i, j = pairs[:, 0], pairs[:, 1]
        cross = np.linalg.norm(np.cross(n[i], n[j]), axis=-1)
        s = radius * np.arctan2(cross, np.sum(n[i] * n[j], -1))
        hit = s < 0.5 * (diameter[i] + diameter[j])
        touching[k, i[hit]] = True
        touching[k, j[hit]] = True
    return touching


def split_kinetic_energy(theta, phi, v_theta, v_phi, *, active, diameter, mass, radius, latitude, gravity, time):
    """The three-way split of the module docstring for one member: dict of (time,) arrays (SPLIT names)."""
    theta, phi = np.asarray(theta, np.float64), np.asarray(phi, np.float64)
    v_theta, v_phi = np.asarray(v_theta, np.float64), np.asarray(v_phi, np.float64)
    keep = np.asarray(active, bool)
    theta, phi, v_theta, v_phi = theta[:, keep], phi[:, keep], v_theta[:, keep], v_phi[:, keep]
    diameter = np.broadcast_to(np.asarray(diameter, np.float64), keep.shape)[keep]
    mass = np.broadcast_to(np.asarray(mass, np.float64), keep.shape)[keep]
    radius, gravity = float(radius), float(gravity)
    rho = radius * np.sin(theta)
    inertia = np.sum(mass * rho**2, -1)
    l_z = np.sum(mass * rho * v_phi, -1)
    omega = l_z / inertia
    ke_prime = 0.5 * mass * (v_theta**2 + (v_phi - omega[:, None] * rho) ** 2)
    energy = 0.5 * mass * (v_theta**2 + v_phi**2) + mass * gravity * radius * np.cos(theta)
    time = np.asarray(time, np.float64)
    step = np.median(np.diff(time)) if time.size > 1 else 1.0
    size = 2 * int(round(plan.FREE_WINDOW / 2 / step)) + 1
    touching = contacts_per_record(theta, phi, diameter, radius, latitude)
    touched = maximum_filter1d(touching.astype(np.int8), size, axis=0, mode="nearest") > 0
    spread = (maximum_filter1d(energy, size, axis=0, mode="nearest")
              - minimum_filter1d(energy, size, axis=0, mode="nearest"))
    changed = spread > plan.FREE_TOLERANCE * np.maximum(1.0, np.abs(energy))
    free = ~touched & ~changed
    return {"rotation": l_z**2 / (2 * inertia), "free": np.sum(np.where(free, ke_prime, 0.0), -1),
            "interacting": np.sum(np.where(free, 0.0, ke_prime), -1), "n_free": free.sum(-1).astype(np.float64)}


def _sweep_members(ds: xr.Dataset, value_dim: str, gravity: float, split: bool):
    """Yield (identifiers, series) for every member of one sweep Dataset."""
    latitudes = ds["latitude"].values if "latitude" in ds.data_vars else None
    for ir, radius in enumerate(ds.radius.values):
        latitude = np.radians(float(latitudes[ir])) if latitudes is not None else np.radians(float(ds.attrs["latitude"]))
        for i_n, n in enumerate(ds.n.values):
            active = ds["active"].values[i_n].astype(bool)
            for rep in ds.replica.values:
                member = ds.isel(radius=ir, n=i_n, replica=int(rep))
                series = {name: member[name].values.astype(np.float64) for name in TABLE_SERIES[:4]}
                if split and "trajectory_v_theta" in member:
                    series.update(split_kinetic_energy(
                        member.trajectory_theta.values, member.trajectory_phi.values,
                        member.trajectory_v_theta.values, member.trajectory_v_phi.values, active=active,
                        diameter=member.diameter.values, mass=member["mass"].values, radius=radius,
                        latitude=latitude, gravity=gravity, time=ds.time.values))
                else:
                    series.update({"rotation": member.kinetic_energy_rotation.values.astype(np.float64),
                                   **{k: np.full(ds.sizes["time"], np.nan) for k in SPLIT[1:]}})
                value = float(radius) if value_dim == "radius" else float(n)
                ident = dict(value=value, radius=float(radius), n_disks=int(active.sum()), replica=int(rep),
                             seed=int(ds.member_seed.values[int(rep)]), status=str(member.member_status.values))
                yield ident, series


def member_table(parts, *, value_dim: str, study: str, attrs: dict | None = None, split: bool = True) -> xr.Dataset:
    """The per-replica table of one study from its sweep Datasets (``parts``, on one time axis, or a prefix of it
    for a sweep stopped early because every member hit a guard).

    ``value_dim`` is "radius" or "n": the value each member stands for in the study's trend.  The split is
    computed only where the sweeps recorded velocities (``trajectory=True``) and ``split`` is set; elsewhere
    free / interacting / n_free are NaN.
    """
    rows, columns = [], {name: [] for name in TABLE_SERIES}
    # A sweep whose members all stopped at a guard ends early: its time axis is then a prefix of the others',
    # and its members' series are padded with NaN (their status says why; the verdicts leave them out).
    time = max((ds.time.values for ds in parts), key=len)
    for ds in parts:
        length = ds.sizes["time"]
        if length > len(time) or not np.allclose(ds.time.values, time[:length]):
            raise ValueError(f"study {study}: its parts have different time axes")
        gravity = float(ds.attrs.get("gravity", 1.0))
        for ident, series in _sweep_members(ds, value_dim, gravity, split):
            rows.append(ident)
            for name in TABLE_SERIES:
                columns[name].append(np.concatenate([series[name], np.full(len(time) - length, np.nan)]))
    data = {name: (("member", "time"), np.asarray(columns[name], np.float64)) for name in TABLE_SERIES}
    for key in ("value", "radius", "n_disks", "replica", "seed"):
        data[key] = ("member", np.asarray([r[key] for r in rows]))
    data["status"] = ("member", np.asarray([r["status"] for r in rows], dtype=object))
    table = xr.Dataset(data, coords={"time": np.asarray(time, np.float64)})
    first = parts[0].attrs
    table.attrs.update({k: first[k] for k in ("dt", "gravity", "ablation", "x64", "integrator", "speed",
                                              "zero_momentum", "flat") if k in first})

    table.attrs.update(study=study, value_dim=value_dim, format="sphere_md", kind="claims_table", **library_versions(),
                       **(attrs or {}))
    for name in TABLE_SERIES:
        table[name].attrs["units"] = "1" if name == "n_free" else "m g d"
    return table


def write_table(table: xr.Dataset, path: str) -> None:
    """The table as compressed float32 netCDF (atomic): energies to 7 digits are all the verdicts use."""

    out = table.copy()
    for name in TABLE_SERIES:
        out[name] = out[name].astype(np.float32)
    encoding = {name: {"zlib": True, "complevel": 5} for name in TABLE_SERIES}
    write_netcdf(out, path, encoding=encoding)
