"""Sweeps: a (radius, n, replica) grid as one vmapped run (:func:`sweep`), its file in the contract.md layout
(:func:`members_dataset`), and the resumption of an interrupted sweep from its checkpoint (:func:`resume_sweep`).
The program they run is :mod:`sphere_md.ensembles`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import jax
import numpy as np
import xarray as xr

from sphere_md import checkpoint as ckpt
from sphere_md import series as series_table
from sphere_md.backend import default_float
from sphere_md.ensembles import (
    _STATE_FIELDS,
    MEMBER_DIMS,
    MembersResult,
    _parse_grid,
    check_grid,
    initial_states,
    simulate_members,
)
from sphere_md.initial import (
    MAX_AREA_FRACTION,
)
from sphere_md.inputs import check_range
from sphere_md.io import (
    FORMAT_NAME,
    MEASURED_ATTRS,
    FileFormatError,
    attr_value,
    label_variables,
    library_versions,
    params_attrs,
    static_params_from_attrs,
)
from sphere_md.params import LEAF_NAMES, Params
from sphere_md.run_config import DEFAULT_SKIN, RunConfig, run_config_of
from sphere_md.simulation import (
    SERIES,
    TRAJECTORY_SERIES,
    checkpoint_template,
    recorded_series,
    resolve_pairs,
    spring_slots_of,
)
from sphere_md.state import State


# ------------------------------------------------------------------------------------------------- datasets
def _member_reshape(values: np.ndarray, shape):
    return values.reshape(tuple(shape) + values.shape[1:])


def members_dataset(result: MembersResult, *, params: Params, radii, ns, replicas: int, steps: int,
                    attrs: dict, band_width=None, checkpoint: bool = False) -> xr.Dataset:
    """A :class:`MembersResult` of a (radius, n, replica) grid in the contract.md sweep layout.

    ``params`` is the batched Params the run used (for the static choices and, in a checkpoint, the exact
    leaves).  With ``checkpoint`` the exact carry and Params leaves are added (:mod:`sphere_md.checkpoint`).
    """
    grid = (len(radii), len(ns), replicas)
    n_members = int(np.prod(grid))
    series = result.series
    data = {}
    for name in SERIES:
        data[name] = (MEMBER_DIMS + ("time",), _member_reshape(series[name], grid))
    for s in (series_table.PAIR_POWER, series_table.SPIN):
        if s.name in series:     # spin's KE with spin only (total_energy includes it)
            data[s.variable] = (MEMBER_DIMS + ("time",), _member_reshape(series[s.name], grid))
    for name, dims in params.surface.extra_series.items():
        data[name] = (MEMBER_DIMS + ("time",) + dims, _member_reshape(series[name], grid))
    if "trajectory_theta" in series:
        for name in TRAJECTORY_SERIES:
            data[name] = (MEMBER_DIMS + ("time", "particle"), _member_reshape(series[name], grid))
    final = result.final_state
    for name in ("theta", "phi", "v_theta", "v_phi", "diameter", "mass"):
        data[name] = (MEMBER_DIMS + ("particle",), _member_reshape(np.asarray(getattr(final, name)), grid))
    if getattr(final, "omega", None) is not None:
        data["omega"] = (MEMBER_DIMS + ("particle",), _member_reshape(np.asarray(final.omega), grid))
    n_max = max(ns)
    data["active"] = (("n", "particle"), (np.arange(n_max)[None, :] < np.asarray(ns)[:, None]).astype(np.int8))
    data["member_seed"] = (("replica",), int(attrs.get("seed", 0)) + np.arange(replicas, dtype=np.int64))
    statuses = result.member_status(steps)
    data["member_status"] = (MEMBER_DIMS, np.array(statuses, dtype=object).reshape(grid))
    data["fault_step"] = (MEMBER_DIMS, np.where(result.fault[:, 0] > 0, result.fault[:, 1], -1).reshape(grid))
    data["fault_disk"] = (MEMBER_DIMS, np.where(result.fault[:, 0] > 0, result.fault[:, 2], -1).reshape(grid))
    per_member = len(ns) * replicas
    latitudes = np.asarray(params.latitude, np.float64)[::per_member]  # the exact latitude of each radius [rad]
    if band_width is not None:
        data["latitude"] = (("radius",), np.degrees(latitudes))
    else:
        data["band_width"] = (("radius",), 2.0 * np.asarray(radii, np.float64) * latitudes)
    coords = {"radius": np.asarray(radii, np.float64), "n": np.asarray(ns, np.int64),
              "replica": np.arange(replicas, dtype=np.int64), "time": np.asarray(series["time"], np.float64)}
    ds = xr.Dataset(data, coords=coords)
    label_variables(ds)
    ds.radius.attrs.update(units="d", long_name="sphere radius R")
    ds["active"].attrs["long_name"] = "1 for a real disk, 0 for a padding slot (per n)"
    ds["member_status"].attrs["long_name"] = "complete, running, or failed: <why> at step <k> (disk <i>)"
    for name in SERIES:
        if name in ds and ds[name].dtype.kind != "f":
            ds[name].attrs["missing_value_note"] = "-1 at records from a member's fault on"
    if "latitude" in ds:
        ds["latitude"].attrs.update(units="degree", long_name="latitude of the parallels, W / 2R")
    if "band_width" in ds:
        ds["band_width"].attrs.update(units="d", long_name="arc length between the parallels, 2 R latitude")
    scalar = dataclasses.replace(params, **{k: float(np.asarray(getattr(params, k)).ravel()[0]) for k in LEAF_NAMES})
    out = {"format": FORMAT_NAME, "kind": "sweep", **params_attrs(scalar), **library_versions()}
    del out["radius"]
    if band_width is not None:
        del out["latitude"]
        out["band_width"] = float(band_width)
    n_failed = int(np.sum(result.fault[:, 0] > 0))
    done = result.done_steps >= steps
    # a checkpoint is "running" while any member runs on, whatever the guards stopped (member_status says which):
    # "failed" is the status of a finished file, which a resumed reproduction does not continue
    if n_failed and (done or n_failed == n_members):
        first = int(np.argmax(result.fault[:, 0] > 0))
        ir, i_n, rep = np.unravel_index(first, grid)
        status = (f"failed: {n_failed} of {n_members} members stopped by a guard (first: radius {radii[ir]:g}, "
                  f"n {ns[i_n]}, replica {rep}: {statuses[first][len('failed: '):]}); see member_status")
    else:
        status = "complete" if done else "running"
    out.update(members=n_members, replicas=replicas, n_max=n_max, n_devices=result.n_devices, status=status)
    out.update(attrs)
    ds.attrs = {k: attr_value(v) for k, v in out.items()}
    if checkpoint:
        ds = ckpt.add_checkpoint(ds, {"carry": result.carry, "params": params})
    return ds


# ----------------------------------------------------------------------------------------------------- sweep
def sweep(params: Params, radii: Sequence[float], ns: Sequence[int], replicas: int = 1, *, seed: int = 0,
          steps: int = 10000, dt: float = 1e-3, record_every: int = 100, integrator: str = "verlet",
          speed: float = 1.0, zero_momentum: bool = False, band_width: float | None = None,
          trajectory: bool = False, guards: bool = True, chunk_steps: int = 20000, force: bool = False,
          dtype=None, shard: bool = True, callback: Callable[[xr.Dataset], object] | None = None,
          resume: xr.Dataset | None = None, attrs: dict | None = None, pairs: str = "auto",
          bidisperse=None, config: RunConfig | None = None) -> xr.Dataset:
    """Simulate every (radius, n, replica) member of a grid as one vmapped program; return the Dataset.

    params        the model (its radius is replaced per member, and its latitude when ``band_width`` is given)
    radii, ns     the sphere radii [d] and disk counts of the grid (distinct values)
    replicas      members per (radius, n); replica r starts from ``random_state(..., seed=seed + r)``
    band_width    instead of params.latitude: the arc length W [d] between the parallels, latitude = W / 2R
                  per radius (then ``latitude`` is a variable over ``radius``)
    steps, dt, record_every, integrator, trajectory, guards, chunk_steps
                  as for :func:`sphere_md.simulation.simulate` (dt in sqrt(d/g))
    speed, zero_momentum
                  the initial velocities, as for :func:`sphere_md.initial.random_state`
    force         run past the accuracy checks (dt > t_c / 10, area fraction up to 0.9), as ``--force``
    dtype         float dtype (default float64 with jax x64 enabled, else float32)
    shard         shard the member axis over all devices when there are several
    pairs         "auto", "all" or "neighbor": the contact pair loop, as for :func:`sphere_md.simulation.simulate`
                  (the choice made is the file attribute ``pairs``; the neighbor list always with spin)
    bidisperse    (D1, D2, FRAC) or None: each member's diameters as ``sphere-md run --bidisperse`` draws them
                  for its seed (:func:`initial_states`); the file attribute ``bidisperse`` is "D1:D2:FRAC"
    With ``params.spin`` (Params(spin=True, k_t=..., wall_friction=...)) every member carries its spins and its
    own tangential springs (the spring history lives on the shared list's pairs, remapped per member); the
    file then has ``kinetic_energy_spin`` over (radius, n, replica, time) and the final ``omega``.
    callback      called after every chunk but the last with the partial Dataset (status "running",
                  exact checkpoint included): write it to keep a resumable file
    resume        such a partial Dataset (e.g. read back from a file): continue it; all other arguments
                  except callback, shard and attrs are then taken from it (:func:`resume_sweep`)
    attrs         extra file attributes
    config        the run options (steps, dt, record_every, integrator, t0, trajectory, guards, chunk_steps, pairs,
                  skin) as one :class:`sphere_md.RunConfig` instead of keywords

    Returns the contract.md sweep Dataset: series over (radius, n, replica, time), final per-disk state over
    (radius, n, replica, particle) padded to max(ns), ``active`` over (n, particle), ``member_status``,
    ``fault_step``/``fault_disk`` and ``member_seed``; attribute ``status`` is "complete" or "failed: ...".
    """
    if resume is not None:
        return resume_sweep(resume, callback=callback, shard=shard, attrs=attrs)
    radii, ns, replicas = _parse_grid(radii, ns, replicas)
    config = run_config_of(config, steps=steps, dt=dt, record_every=record_every, integrator=integrator,
                           trajectory=trajectory, guards=guards, chunk_steps=chunk_steps, pairs=pairs)
    check_range("speed", speed, 0.0)
    steps, dt = config.steps, config.dt
    if bidisperse is not None:
        bidisperse = tuple(float(v) for v in bidisperse)
    check_grid(params, radii, ns, dt=dt, band_width=band_width, force=force, bidisperse=bidisperse)
    mode = resolve_pairs(config.pairs, max(ns), params.spin)
    dtype = np.dtype(dtype or default_float())
    batched_params, states = initial_states(params, radii, ns, replicas, seed=seed, speed=speed,
                                            zero_momentum=zero_momentum, band_width=band_width, dtype=dtype,
                                            max_area_fraction=0.9 if force else MAX_AREA_FRACTION,
                                            bidisperse=bidisperse)
    file_attrs = dict(steps=steps, dt=dt, record_every=config.record_every, integrator=config.integrator_name,
                      t0=config.t0,
                      seed=seed, speed=speed, zero_momentum=int(zero_momentum), trajectory=int(config.trajectory),
                      guards=int(config.guards), checkpoint_every=config.chunk_steps, force=int(force),
                      x64=int(dtype == np.float64), pairs=mode, skin=config.skin,
                      bidisperse="none" if bidisperse is None else ":".join(f"{v:.12g}" for v in bidisperse))
    file_attrs.update(attrs or {})
    grid = dict(params=batched_params, radii=radii, ns=ns, replicas=replicas, steps=steps, band_width=band_width)
    return _run_grid(grid, file_attrs, batched_params, states, None, None, dtype, callback, shard, config.integrator)


def _run_grid(grid, file_attrs, batched_params, states, carry, previous, dtype, callback, shard, integrator=None):
    """Run the members; the run options come from the file attributes (``integrator``: the object itself, when the
    caller has one, else the attributes' registered name)."""
    a = file_attrs

    def on_chunk(partial: MembersResult):
        if callback is not None:
            callback(members_dataset(partial, attrs=a, checkpoint=True, **grid))

    result = simulate_members(batched_params, states, config=run_config_of_attrs(a, integrator), callback=on_chunk,
                              carry=carry, previous=previous, dtype=dtype, shard=shard)
    return members_dataset(result, attrs=a, **grid)


_SWEEP_RUN_ATTRS = ("steps", "dt", "record_every", "integrator", "t0", "seed", "speed", "zero_momentum", "trajectory",
                    "guards", "checkpoint_every", "force", "x64", "pairs")


def run_config_of_attrs(a: dict, integrator=None) -> RunConfig:
    """The RunConfig a sweep file's attributes name (an older file without ``pairs`` ran all pairs, one without
    ``skin`` the default skin); ``integrator``: the object to run instead of the attributes' registered name."""
    return RunConfig(steps=int(a["steps"]), dt=float(a["dt"]), record_every=int(a["record_every"]),
                     integrator=str(a["integrator"]) if integrator is None else integrator,
                     t0=float(a.get("t0", 0.0)), trajectory=bool(int(a["trajectory"])),
                     guards=bool(int(a["guards"])), chunk_steps=int(a["checkpoint_every"]),
                     pairs=str(a.get("pairs", "all")), skin=float(a.get("skin", DEFAULT_SKIN)))


def sweep_config(ds: xr.Dataset) -> dict:
    """The options of the sweep a file holds: radii, ns, replicas, band_width (or None) and the run attributes."""
    a = ds.attrs
    band_width = a.get("band_width")
    return dict(radii=[float(r) for r in ds.radius.values], ns=[int(n) for n in ds["n"].values],
                replicas=int(a.get("replicas", ds.sizes.get("replica", 1))),
                band_width=None if band_width in (None, "none") else float(band_width),
                **{k: a[k] for k in _SWEEP_RUN_ATTRS if k in a})


def resume_sweep(ds: xr.Dataset, *, callback=None, shard: bool = True, attrs: dict | None = None,
                 where: str = "the sweep file") -> xr.Dataset:
    """Continue the sweep checkpointed in ``ds`` (status "running" or "interrupted") to its end.

    Every option comes from the file; the carry and the Params leaves are restored bit for bit, so the
    result equals the uninterrupted sweep's (same machine and precision).  FileFormatError if ``ds`` is
    not a resumable sweep file or its checkpoint does not fit its own options.
    """

    ckpt.check_resumable(ds, "sweep", where)
    missing = [k for k in _SWEEP_RUN_ATTRS if k not in ds.attrs]
    if missing:
        raise FileFormatError(f"{where} lacks the attributes {', '.join(missing)}; it cannot be resumed")
    cfg = sweep_config(ds)
    a = ds.attrs
    dtype = np.dtype(np.float64 if int(a["x64"]) else np.float32)
    if dtype == np.float64 and not jax.config.jax_enable_x64:
        raise FileFormatError(f"{where} is a 64-bit run; resume it with jax x64 enabled (--x64)")
    radii, ns, replicas = cfg["radii"], cfg["ns"], cfg["replicas"]
    n_members, n_max = len(radii) * len(ns) * replicas, max(ns)
    static = static_params_from_attrs(a)
    params_template = dataclasses.replace(static, **{k: np.zeros(n_members, np.float64) for k in LEAF_NAMES})
    batched_params = ckpt.from_variables(ds, params_template, "params", where, host_values=True)
    integrator = str(a["integrator"])
    state_shape = State(*(jax.ShapeDtypeStruct((n_max,), bool if f == "active" else dtype) for f in _STATE_FIELDS))
    member_params = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], batched_params).astype(dtype)
    # with spin every member's springs' history has the length of the shared list's pairs at the checkpoint
    template = checkpoint_template(state_shape, member_params, integrator, spring_slots_of(ds), members=n_members)
    carry = ckpt.from_variables(ds, template, "carry", where)
    grid_shape = (len(radii), len(ns), replicas)
    previous = {"time": ds.time.values}
    names = recorded_series(static, bool(int(a["trajectory"])))
    for name in names:
        var = series_table.variable_of(name)
        if var == "ablation_energy" and var not in ds and str(a.get("ablation", "none")) == "none":
            previous[name] = np.zeros((n_members,) + ds.time.shape, ds["kinetic_energy"].dtype)  # an older file
            continue
        if var not in ds:
            raise FileFormatError(f"{where} lacks the series {var}; it cannot be resumed")
        values = ds[var].values
        if values.shape[:3] != grid_shape:
            raise FileFormatError(f"{where}: {var} has shape {values.shape}, its grid needs {grid_shape} first")
        previous[name] = values.reshape((n_members,) + values.shape[3:])
    computed = (*MEASURED_ATTRS, "n_devices")
    file_attrs = {k: v for k, v in a.items() if k not in computed and not ckpt.is_checkpoint_attr(k)}
    file_attrs.update(attrs or {})
    grid = dict(params=batched_params, radii=radii, ns=ns, replicas=replicas, steps=int(a["steps"]),
                band_width=cfg["band_width"])
    return _run_grid(grid, file_attrs, batched_params, None, carry, previous, dtype, callback, shard)
