"""What the resumable experiment scripts share: a batch computed once and kept as a netCDF file, and a text
result written whole or not at all (experiments/steady_sensitivity_reference.py, window_bias_variance.py)."""

from __future__ import annotations

import os
import pathlib
import time

import xarray as xr

from sphere_md.io import write_netcdf


def cached_batch(path: pathlib.Path, compute) -> xr.Dataset:
    """The Dataset in ``path`` if a previous run wrote it, else ``compute()``'s, written there (atomically) with
    its wall time in the attribute ``wall_time_s`` [s]."""
    if path.exists():
        with xr.open_dataset(path) as ds:
            return ds.load()
    started = time.perf_counter()
    ds = compute()
    ds.attrs["wall_time_s"] = time.perf_counter() - started
    path.parent.mkdir(parents=True, exist_ok=True)
    write_netcdf(ds, path)
    return ds


def write_text(path, text: str) -> None:
    """``text`` into ``path`` (its folder created) through a temporary file and a rename."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def publish(text: str, path=None) -> int:
    """Print a script's result table and, with ``path``, write it there (:func:`write_text`); the exit status 0."""
    print(text)
    if path:
        write_text(path, text)
    return 0
