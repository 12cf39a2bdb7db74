"""The observables of a run file: its Params and States, :func:`analyze` of the final state and
:func:`structure_series` over the records of a trajectory."""

from __future__ import annotations

import os

import numpy as np
import xarray as xr

from sphere_md.analysis.dynamics import contact_stress, coordination, granular_temperature
from sphere_md.analysis.geometry import _da
from sphere_md.analysis.structure import bond_order, defects, pair_correlation
from sphere_md.backend import default_float
from sphere_md.io import open_sphere_md, params_from_attrs
from sphere_md.params import LEAF_NAMES, Params
from sphere_md.state import State, make_state


def _dataset(ds_or_path) -> xr.Dataset:
    if isinstance(ds_or_path, xr.Dataset):
        return ds_or_path

    return open_sphere_md(os.fspath(ds_or_path))


def _value(ds: xr.Dataset, name, default=None):
    """A model option: a scalar variable or coordinate (a selected sweep member) first, else the attribute."""
    if name in ds.variables and ds[name].ndim == 0:
        return ds[name].values.item()
    return ds.attrs.get(name, default)


def params_from_dataset(ds_or_path) -> Params:
    """The Params of a run file (or of one sweep member selected with ``.isel``): options from its attributes."""
    ds = _dataset(ds_or_path)
    return params_from_attrs({**ds.attrs, **{name: _value(ds, name) for name in LEAF_NAMES}})


def state_from_dataset(ds_or_path, record: int | None = None) -> State:
    """The final State of a run file, or (``record`` = time index) the positions of one trajectory record.

    A trajectory stores positions only: that State's velocities are NaN, so a velocity-dependent observable
    (granular temperature, contact stress) of it is NaN rather than silently wrong.
    """
    ds = _dataset(ds_or_path)
    active = ds["active"].values.astype(bool) if "active" in ds else None
    diameter = ds["diameter"].values if "diameter" in ds else None
    mass = ds["mass"].values if "mass" in ds else None
    if record is None:
        fields = [ds[v].values for v in ("theta", "phi", "v_theta", "v_phi")]
    else:
        if "trajectory_theta" not in ds:
            raise ValueError("this file holds no trajectory (run with --trajectory)")
        theta = ds["trajectory_theta"].isel(time=record).values
        nan = np.full_like(theta, np.nan, dtype=np.float64)
        fields = [theta, ds["trajectory_phi"].isel(time=record).values, nan, nan]
    return make_state(*(np.asarray(f, np.float64) for f in fields), active=active, diameter=diameter, mass=mass,
                      dtype=default_float())


def _scalars(ds: xr.Dataset, prefix=""):
    return {prefix + k: v for k, v in ds.data_vars.items() if v.ndim == 0}


def analyze(ds_or_path, **options) -> xr.Dataset:
    """Every observable of a run file's final state in one Dataset (scalars, per-disk arrays, g(s), stress).

    ``options`` are passed on by prefix: ``g_*`` to :func:`pair_correlation` (e.g. ``g_s_max=4``), ``t_*`` to
    :func:`granular_temperature`, ``psi_*`` to :func:`bond_order`, ``wall_layer`` to bond order and defects.
    """
    ds = _dataset(ds_or_path)
    params, state = params_from_dataset(ds), state_from_dataset(ds)
    pick = lambda p: {k[len(p):]: v for k, v in options.items() if k.startswith(p)}  # noqa: E731
    layer = {"wall_layer": options["wall_layer"]} if "wall_layer" in options else {}
    temp = granular_temperature(state, params, **pick("t_"))
    coord = coordination(state, params)
    order = bond_order(state, params, **pick("psi_"), **layer)
    topo = defects(state, params, **layer)
    stress = contact_stress(state, params)
    g = pair_correlation(state, params, **pick("g_"))
    out = xr.Dataset({
        "granular_temperature": temp["granular_temperature"],
        **_scalars(coord), **_scalars(order), **_scalars(topo),
        "contact_stress": stress["stress"], "contact_pressure": stress["pressure"],
        "coordination": coord["coordination"], "wall_contacts": coord["wall_contacts"],
        "psi6_abs": order["psi6_abs"], "voronoi_neighbors": topo["voronoi_neighbors"],
        "boundary": topo["boundary"], "g": g["g"],
    })
    out.attrs.update({k: v for k, v in ds.attrs.items() if k in ("radius", "latitude", "n", "flat", "status")})
    return out


def structure_series(ds_or_path, *, neighbor_factor: float = 1.25, wall_layer: float | None = None) -> xr.Dataset:
    """Position-only observables on every trajectory record of a run file written with ``--trajectory``.

    Over ``time``: ``mean_coordination`` (Z), ``psi6_local``, ``n5``, ``n7`` (interior), as defined in
    :func:`coordination`, :func:`bond_order` and :func:`defects`.
    """
    ds = _dataset(ds_or_path)
    params = params_from_dataset(ds)
    rows = []
    for k in range(ds.sizes["time"]):
        state = state_from_dataset(ds, record=k)
        coord = coordination(state, params)
        order = bond_order(state, params, neighbor_factor=neighbor_factor, wall_layer=wall_layer)
        topo = defects(state, params, wall_layer=wall_layer)
        rows.append([float(coord["mean_coordination"]), float(order["psi6_local"]), int(topo["n5"]), int(topo["n7"])])
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    names = [("mean_coordination", "mean disk-disk contacts per disk"), ("psi6_local", "mean |psi_6| (interior)"),
             ("n5", "interior 5-fold disks"), ("n7", "interior 7-fold disks")]
    return xr.Dataset({name: _da(rows[:, c], ("time",), "1", long) for c, (name, long) in enumerate(names)},
                      coords={"time": ds["time"]})
