"""netCDF files in the contract.md layout: results -> xarray, atomic writes, reading states back.

Every file is written to a temporary name in the target folder, flushed and fsynced, then renamed over the
target, so a reader never sees a half-written file and an interrupted write leaves the old file intact.
netCDF attributes cannot hold booleans or None: flags are stored as 0/1 and an absent choice as "none".
"""

from __future__ import annotations

import math
import os
from importlib import metadata

import numpy as np
import xarray as xr

from sphere_md import series as series_table
from sphere_md._version import __version__
from sphere_md.atomic import atomic_output  # noqa: F401  (re-exported: sphere_md.io.atomic_output)
from sphere_md.compile_cache import TIMING_ATTRS
from sphere_md.params import LEAF_NAMES, Params
from sphere_md.state import State, make_state

FORMAT_NAME = "sphere_md"
SERIES_ATTRS = series_table.labels()      # {file variable: (units, long name)} of every recorded series


_LIBRARIES = (("jax", "jax_version"), ("jaxlib", "jaxlib_version"), ("jax-md", "jax_md_version"))

#: the attributes a run measures about itself (its status, wall and compile time, the libraries it ran on): a
#: resumed run or sweep writes its own, never the file's
MEASURED_ATTRS = ("status", "wall_time_s", "sphere_md_version", *(key for _, key in _LIBRARIES), *TIMING_ATTRS)


def library_versions() -> dict:
    """Versions stored in every file: sphere_md, jax, jaxlib, jax-md (read without importing jax-md)."""
    out = {"sphere_md_version": __version__}
    for dist, key in _LIBRARIES:
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = "none"
    return out


def attr_value(value):
    """A value netCDF can store as an attribute: bool -> 0/1, None -> "none", numpy scalars -> Python."""
    if value is None:
        return "none"
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "shape") and getattr(value, "shape", None) == ():
        return np.asarray(value).item()
    return value


def static_params_from_attrs(attrs) -> Params:
    """The Params of a file's static choices (surface, clamp_normal, contact_law, ablation, spin), every leaf at its
    default: the one reading of them for resume, sweeps and analysis (a file without ``surface`` predates it: its
    ``flat`` says strip or band)."""
    surface = str(attrs.get("surface", "strip" if int(attrs.get("flat", 0)) else "band"))
    return Params(surface_name=surface, clamp_normal=bool(int(attrs.get("clamp_normal", 0))),
                  contact_law=str(attrs.get("contact_law", "linear")), ablation=str(attrs.get("ablation", "none")),
                  spin=bool(int(attrs.get("spin", 0))))


def params_from_attrs(attrs) -> Params:
    """The Params a file's attributes describe, the inverse of :func:`params_attrs`: the static choices
    (:func:`static_params_from_attrs`) and every leaf (latitude in degrees, "none" without parallels); a leaf the
    file lacks (an older version's) keeps its default.  The one reading of a file's model for resume, analysis and
    export (a sweep member's radius and latitude are variables: pass them in ``attrs``)."""
    defaults = Params()
    leaves = {}
    for name in LEAF_NAMES:
        value = attrs.get(name)
        if value is None:
            leaves[name] = getattr(defaults, name)
        elif name == "latitude":
            leaves[name] = latitude_of_attrs({"latitude": value}, defaults.latitude)
        else:
            leaves[name] = float(value)
    return static_params_from_attrs(attrs).replace(**leaves)


def latitude_of_attrs(attrs, default: float = math.radians(45.0)) -> float:
    """The latitude [rad] a file's attributes give (stored in degrees), ``default`` where it is "none" (a surface
    without parallels)."""
    value = attrs.get("latitude", "none")
    return default if isinstance(value, str) and value == "none" else math.radians(float(value))


def params_attrs(params) -> dict:
    """The model options of contract.md as attributes (latitude in degrees)."""
    return {
        "radius": float(params.radius),
        # "none" on a surface without parallels (contract.md)
        "latitude": math.degrees(float(params.latitude)) if params.surface.walls else "none",
        "k_n": float(params.k_n),
        "gamma_n": float(params.gamma_n),
        "gamma_s": float(params.gamma_s),
        "mu": float(params.mu),
        "wall_restitution": float(params.wall_restitution),
        "gravity": float(params.gravity),
        "drive_amplitude": float(params.drive_amplitude),
        "drive_frequency": float(params.drive_frequency),
        "flat": int(params.flat),
        "surface": params.surface_name,
        "clamp_normal": int(params.clamp_normal),
        "contact_law": params.contact_law,
        "ablation": params.ablation,
        "spin": int(params.spin),
        "k_t": float(params.k_t),
        "wall_friction": float(params.wall_friction),
    }


def label_variables(ds: xr.Dataset) -> None:
    """Units and long names of a run's or a sweep's series and final state, in place (one table for both)."""
    for name, (units, long_name) in SERIES_ATTRS.items():
        if name in ds:
            ds[name].attrs.update(units=units, long_name=long_name)
    for name, units in (("theta", "rad"), ("phi", "rad"), ("v_theta", "sqrt(g d)"), ("v_phi", "sqrt(g d)")):
        ds[name].attrs["units"] = units
    if "omega" in ds:
        ds["omega"].attrs.update(units="sqrt(g / d)", long_name="disk spin about the normal")
    ds.time.attrs["units"] = "sqrt(d / g)"


def to_xarray(result, attrs: dict | None = None) -> xr.Dataset:
    """A :class:`sphere_md.simulation.SimulationResult` as an xarray Dataset in the contract.md layout.

    Series over ``time``; the final state over ``particle`` (theta, phi, v_theta, v_phi, plus ``active``,
    ``diameter`` and ``mass``); with a trajectory, ``trajectory_theta``/``trajectory_phi`` and the velocities
    ``trajectory_v_theta``/``trajectory_v_phi`` over (time, particle).  Attributes: every model and run
    option, versions, and ``status``.
    """
    series = result.series
    data = {}
    for s in (*series_table.ALWAYS, series_table.PAIR_POWER, series_table.SPIN):
        if s.name in series:     # spin's KE with --spin only (total_energy includes it)
            data[s.variable] = ("time", np.asarray(series[s.name]))
    for name, dims in result.params.surface.extra_series.items():
        data[name] = (("time",) + dims, np.asarray(series[name]))
    state = result.final_state
    for name in ("theta", "phi", "v_theta", "v_phi", "diameter", "mass"):
        data[name] = ("particle", np.asarray(getattr(state, name)))
    data["active"] = ("particle", np.asarray(state.active).astype(np.int8))
    if getattr(state, "omega", None) is not None:
        data["omega"] = ("particle", np.asarray(state.omega))
    for s in series_table.TRAJECTORY:
        if s.name in series:
            data[s.variable] = (("time", "particle"), np.asarray(series[s.name]))
    ds = xr.Dataset(data, coords={"time": np.asarray(series["time"], dtype=np.float64)})
    label_variables(ds)
    out = {"format": FORMAT_NAME, **params_attrs(result.params), **library_versions()}
    out.update({k: v for k, v in result.options.items()})
    out["n"] = int(np.sum(np.asarray(state.active)))
    out["status"] = result.status
    if attrs:
        out.update(attrs)
    ds.attrs = {k: attr_value(v) for k, v in out.items()}
    return ds


def write_netcdf(ds: xr.Dataset, path, encoding: dict | None = None):
    """Write ``ds`` to ``path`` atomically (temporary file in the same folder, fsync, rename)."""
    with atomic_output(path, ".nc") as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding)


def compressed_encoding(ds: xr.Dataset, level: int = 4, max_chunk_bytes: int = 4 << 20) -> dict:
    """netCDF4 encoding: every numeric variable zlib-compressed (with shuffle) in chunks of at most ~4 MiB.

    A chunk spans whole trailing dims (a member's full series, a disk's full state) and is cut along the
    leading dims first, so reading one member's series or one variable over all members stays cheap.
    Strings (vlen) cannot be compressed in netCDF4 and are left alone; compression is lossless.
    """
    encoding = {}
    for name, var in ds.variables.items():
        if var.dtype.kind not in "biuf" or var.ndim == 0:
            continue
        chunks = list(var.shape)
        k = 0
        while int(np.prod(chunks)) * var.dtype.itemsize > max_chunk_bytes and k < len(chunks):
            if chunks[k] > 1:
                chunks[k] = max(1, chunks[k] // 2)
            else:
                k += 1
        encoding[name] = {"zlib": True, "complevel": level, "shuffle": True,
                          "chunksizes": tuple(max(1, c) for c in chunks)}
    return encoding


class FileFormatError(ValueError):
    """A file that is not a (complete) sphere_md file."""


def open_sphere_md(path) -> xr.Dataset:
    """Open a file this tool wrote, loaded into memory; FileFormatError for a missing, foreign or truncated file."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileFormatError(f"file {path!r} does not exist")
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
    except Exception as exc:  # netCDF4 raises OSError / RuntimeError / ValueError for damaged files
        raise FileFormatError(f"{path!r} is not a readable netCDF file ({type(exc).__name__}: {exc})") from None
    if ds.attrs.get("format") != FORMAT_NAME:
        raise FileFormatError(f"{path!r} was not written by sphere_md (no format = \"{FORMAT_NAME}\" attribute)")
    return ds


def read_final_state(path, dtype=None) -> tuple[State, dict]:
    """The final State stored in a ``run`` file and its attributes (for ``--init``)."""
    ds = open_sphere_md(path)
    missing = [v for v in ("theta", "phi", "v_theta", "v_phi") if v not in ds]
    if missing:
        raise FileFormatError(f"{os.fspath(path)!r} holds no final state (missing {', '.join(missing)})")
    if "particle" not in ds.dims or any(ds[v].dims != ("particle",) for v in ("theta", "phi", "v_theta", "v_phi")):
        raise FileFormatError(f"{os.fspath(path)!r} is not a single-run file (its state is not over 'particle')")
    active = ds["active"].values.astype(bool) if "active" in ds else None
    values = [ds[v].values for v in ("theta", "phi", "v_theta", "v_phi")]
    if not all(np.all(np.isfinite(v)) for v in values):
        raise FileFormatError(f"{os.fspath(path)!r} holds a non-finite state (a failed run?)")
    state = make_state(*values, active=active,
                       diameter=ds["diameter"].values if "diameter" in ds else None,
                       mass=ds["mass"].values if "mass" in ds else None, dtype=dtype)
    if active is not None and not active.all():
        keep = np.flatnonzero(active)
        state = State(*(getattr(state, f)[keep] for f in ("theta", "phi", "v_theta", "v_phi", "active",
                                                           "diameter", "mass")))
    return state, dict(ds.attrs)
