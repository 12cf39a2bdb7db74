"""Ensembles as one compiled program: every (radius, n, replica) member of a sweep simulated together.

:func:`sweep` draws each member's initial state exactly as a single run would (``random_state`` at the
member's own radius and n, seed ``seed + replica``), pads every state to the largest n with
:func:`sphere_md.initial.pad_state` (inactive slots feel and exert nothing and count in no observable), stacks
the members along a leading *member* axis, and runs :func:`sphere_md.simulation.scan_records` under
``jax.vmap`` over a batched SimCarry and batched Params leaves.  Radius, latitude and every other Params leaf
are traced values, so one compilation serves the whole grid (the model *choices*, Params' static fields, are
shared by all members).  ``advance_members._cache_size()`` (JAX's own count of the programs it holds) says how
often it was compiled.

The run goes in chunks, as :func:`sphere_md.simulation.simulate` does: after each chunk ``callback`` gets the
partial Dataset (status "running") with an exact checkpoint (:mod:`sphere_md.checkpoint`), and a run can be
continued from such a Dataset with ``resume=``.

With more than one device (GPUs, or CPU devices forced with
``XLA_FLAGS=--xla_force_host_platform_device_count=K``) the member axis is sharded over all of them with a
``NamedSharding`` on a 1-D ``Mesh`` (members padded with copies of member 0 to a multiple of the device
count; the copies are dropped).  With ``jax.distributed`` initialised on several hosts the same code spans
all their devices; see docs/scaling.md.

Guards act per member: a member whose guard fires is frozen at its last good state, its records from the
fault on are NaN (``n_contacts``: -1), and ``member_status`` says why; the others run on.  The run stops early
only when every member has faulted.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md import capacities
from sphere_md.backend import default_float
from sphere_md.compile_options import RUN_ONCE
from sphere_md.driver import CompileAhead, run_chunks
from sphere_md.integrators import get_integrator
from sphere_md.member_states import (  # noqa: F401  (the grid's members, re-exported)
    _STATE_FIELDS,
    _parse_grid,
    check_grid,
    initial_states,
    member_latitude,
    member_params,
)
from sphere_md.params import Params
from sphere_md.program_store import stored_jit
from sphere_md.run_config import DEFAULT_SKIN, RunConfig, run_config_of
from sphere_md.simulation import (
    FAULTS,
    attach_neighbors,
    initial_carry,
    observe,
    recorded_series,
    regrow_neighbors,
    resolve_pairs,
    scan_records,
    without_neighbors,
)
from sphere_md.state import State

MEMBER_DIMS = ("radius", "n", "replica")


MEMBER_AXIS = "members"


VMAP_AXIS = "member"  # the vmapped member axis inside the program (the members agree on neighbor-list rebuilds)


# ----------------------------------------------------------------------------------------------- the program
def _members_scan(carry, params, dt, t_start, stop_step=None, *, integrator, n_records, record_every, trajectory,
                  guards):
    """scan_records vmapped over the leading member axis of ``carry`` and of every Params leaf (``stop_step``:
    the run's last step, shared by the members)."""
    def one(c, p):
        return scan_records(c, p, dt, t_start, integrator=integrator, n_records=n_records,
                            record_every=record_every, trajectory=trajectory, guards=guards, axis_name=VMAP_AXIS,
                            stop_step=stop_step)

    return jax.vmap(one, axis_name=VMAP_AXIS)(carry, params)


advance_members = stored_jit(_members_scan,
                             static_argnames=("integrator", "n_records", "record_every", "trajectory", "guards"))


advance_members.__doc__ = ("Jitted, member-vmapped :func:`sphere_md.simulation.scan_records`: one compilation "
                           "per integrator, chunk length, record interval, member count and padded N.")


@functools.partial(jax.jit, static_argnames=("integrator", "trajectory"))
def _observe_members(carry, params, t, integrator, trajectory):
    return jax.vmap(lambda c, p: observe(c, p, t, integrator, trajectory))(carry, params)


@functools.partial(jax.jit, static_argnames=("integrator",), compiler_options=RUN_ONCE)
def _final_members(carry, params, integrator):
    return jax.vmap(get_integrator(integrator).to_state)(carry.integrator, params)


@functools.partial(jax.jit, static_argnames=("integrator",))
def _initial_members(states: State, params: Params, integrator: str, t0, neighbors=None):
    if neighbors is None:
        return jax.vmap(lambda s, p: initial_carry(s, p, integrator, t0))(states, params)
    return jax.vmap(lambda s, p, nb: initial_carry(s, p, integrator, t0, neighbors=nb))(states, params, neighbors)


@stored_jit(static_argnames=("integrator", "trajectory"), compiler_options=RUN_ONCE)
def _start_members(states: State, params: Params, integrator, t0, neighbors, trajectory):
    """(the members' initial carry, their records at t0): the start as one program (one compilation, not two)."""
    carry = _initial_members(states, params, integrator, t0, neighbors)
    return carry, _observe_members(carry, params, t0, integrator, trajectory)


@functools.partial(jax.jit, compiler_options=RUN_ONCE)
def _embedded_members(states: State, params: Params):
    return jax.vmap(lambda s, p: p.surface.embed(s.theta, s.phi, s.v_theta, s.v_phi)[0])(states, params)


# ------------------------------------------------------------------------------------------------- sharding
def member_sharding():
    """NamedSharding of the member axis over all devices (None with one device), and the device count."""
    devices = jax.devices()
    if len(devices) == 1:
        return None, 1
    mesh = jax.sharding.Mesh(np.array(devices), (MEMBER_AXIS,))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MEMBER_AXIS)), len(devices)


def _pad_members(tree, n_padded):
    """Host arrays with the member axis padded to ``n_padded`` by repeating member 0."""
    def pad(x):
        x = np.asarray(x)
        extra = n_padded - x.shape[0]
        return x if extra == 0 else np.concatenate([x, np.repeat(x[:1], extra, axis=0)])

    return jax.tree_util.tree_map(pad, tree)


def _to_devices(tree, sharding):
    """Place host arrays (leading member axis) on the devices; works across processes (jax.distributed)."""
    if sharding is None:    # the dtype canonicalised on the host: an eager jnp conversion compiles a program a leaf
        def canonical(x):
            x = np.asarray(x)
            return jax.device_put(x.astype(jax.dtypes.canonicalize_dtype(x.dtype), copy=False))

        return jax.tree_util.tree_map(canonical, tree)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree_util.tree_map(put, tree)


def _to_host(tree, n_members):
    """Numpy copies of the first ``n_members`` members (gathered from every process when distributed)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        tree = multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n_members], jax.device_get(tree))


# ---------------------------------------------------------------------------------------------- the host loop
@dataclasses.dataclass
class MembersResult:
    """What :func:`simulate_members` returns (host numpy arrays, leading axis = member).

    series       dict of (M, T) arrays by simulate's names (plus ``time`` (T,)); records at or after a
                 member's fault are NaN (``n_contacts``: -1)
    final_state  State of (M, N) arrays: each member's last good state
    carry        the exact checkpoint (host copy), or None when not asked for
    fault        (M, 3) int: fault code (0 = fine), step and disk (-1 when fine)
    done_steps   steps done by the run (every member not faulted has done these)
    n_devices    devices the member axis was sharded over
    """

    series: dict
    final_state: State
    carry: object
    fault: np.ndarray
    done_steps: int
    n_devices: int

    def member_status(self, total_steps: int) -> list[str]:
        out = []
        for code, step, disk in self.fault:
            if code:
                out.append(f"failed: {FAULTS[int(code)]} at step {int(step)} (disk {int(disk)})")
            else:
                out.append("complete" if self.done_steps >= total_steps else "running")
        return out


def _mask_faulted(series: dict, fault: np.ndarray, record_steps: np.ndarray) -> dict:
    out = {}
    bad = (fault[:, 0] > 0)[:, None] & (record_steps[None, :] >= fault[:, 1][:, None])
    for name, values in series.items():
        if name == "time":
            out[name] = values
            continue
        mask = bad.reshape(bad.shape + (1,) * (values.ndim - 2))
        if values.dtype.kind == "f":
            out[name] = np.where(mask, np.nan, values).astype(values.dtype)
        else:
            out[name] = np.where(mask, -1, values).astype(values.dtype)
    return out


def simulate_members(params: Params, states: State | None, *, steps: int = 10000, dt: float = 1e-3,
                     record_every: int = 100, integrator: str = "verlet", t0: float = 0.0, trajectory: bool = False,
                     guards: bool = True, chunk_steps: int = 20000,
                     callback: Callable[[MembersResult], object] | None = None, carry=None,
                     previous: dict | None = None, dtype=None, shard: bool = True, pairs: str = "auto",
                     skin: float = DEFAULT_SKIN, config: RunConfig | None = None) -> MembersResult:
    """Run M members together: ``params`` leaves and ``states`` fields carry a leading member axis.

    The engine behind :func:`sweep` (use that for grids).  Chunks, records and times are those of
    :func:`sphere_md.simulation.simulate` (the same driver, :func:`sphere_md.driver.run_chunks`), so member m
    equals ``simulate(params[m], states[m])`` up to the round-off of a different summation order.
    ``callback(partial)`` runs after every chunk but the last, with the exact host ``carry`` for a checkpoint.
    To continue, pass that ``carry`` (host arrays, M members), the ``previous`` series (unmasked or masked: masked
    records are masked again) and ``dtype``; ``states`` is then unused.
    ``pairs``, ``skin``: as for :func:`sphere_md.simulation.simulate` ("auto" decides on the padded N); with the
    neighbor list the capacities are shared by the members, they rebuild together, and an overflow of any
    member redoes the chunk for all.  ``config``: the run options as one :class:`sphere_md.RunConfig`.
    """
    config = run_config_of(config, steps=steps, dt=dt, record_every=record_every, integrator=integrator, t0=t0,
                           trajectory=trajectory, guards=guards, chunk_steps=chunk_steps, pairs=pairs, skin=skin)
    integrator, trajectory, t0 = config.stepper, config.trajectory, config.t0
    if dtype is None:
        dtype = np.dtype(states.theta.dtype) if states is not None else default_float()
    params = params.astype(dtype)
    all_steps = np.concatenate([[0], config.record_steps])
    sharding, n_devices = member_sharding() if shard else (None, 1)
    n_members = int(np.shape(params.radius)[0])
    n_padded = -(-n_members // n_devices) * n_devices
    dev_params = _to_devices(_pad_members(params, n_padded), sharding)
    dt_arr, t0_arr = jnp.asarray(config.dt, dtype), jnp.asarray(t0, dtype)
    series_names = recorded_series(params, trajectory)
    # disk slots per member: (M, N) state fields, or the (M, N, ...) leaves of the integrator carry
    leaf = states.theta[0] if carry is None else jax.tree_util.tree_leaves(carry.integrator)[0][0]
    n_slots = int(np.shape(leaf)[0])
    mode = resolve_pairs(config.pairs, n_slots, params.spin)

    def place(tree):
        return tree if sharding is None else _to_devices(jax.device_get(tree), sharding)

    chunk = config.chunk_records
    options = dict(integrator=integrator, n_records=chunk, record_every=config.record_every, trajectory=trajectory,
                   guards=config.guards)
    # traced: every run length shares one program; the last record closes at the last step (sphere_md.records)
    stop_step = jnp.asarray(np.asarray(config.steps, jax.dtypes.canonicalize_dtype(np.int64)))
    ahead = None
    if carry is None:
        dev_states = _to_devices(_pad_members(states, n_padded), sharding)
        nbrs = None
        if mode == "neighbor":
            # sized for the densest pile any member can reach (sphere_md.capacities): the sweep compiles once
            nbrs = place(capacities.allocate(_embedded_members(dev_states, dev_params), dev_states, dev_params,
                                             config.skin))
        if sharding is None and config.n_records > 0:
            # (sharded members would be lowered for other shardings than the shapes say: no compile ahead there)
            start_shape = _start_members.eval_shape(dev_states, dev_params, integrator, t0_arr, nbrs, trajectory)[0]
            ahead = CompileAhead(advance_members, start_shape, dev_params, dt_arr, t0_arr, stop_step, **options)
        dev_carry, first = _start_members(dev_states, dev_params, integrator, t0_arr, nbrs, trajectory)
        first = _to_host(first, n_members)
        series = {k: [np.asarray(first[k])[:, None]] for k in series_names}
        series["time"] = [np.array([t0], np.float64)]
    else:
        dev_carry = _to_devices(_pad_members(carry, n_padded), sharding)
        dev_carry = place(attach_neighbors(dev_carry, dev_params, integrator, mode, config.skin, batched=True))
        series = {k: [np.asarray(previous[k])] for k in series_names}
        series["time"] = [np.asarray(previous["time"], np.float64)]
    done = dict(records=sum(len(t) for t in series["time"]) - 1)

    def fault_table(c):
        host = _to_host((c.fault, c.fault_step, c.fault_disk), n_members)
        return np.stack(host, axis=1).astype(np.int64)

    def result(c, with_carry):
        fault = fault_table(c)
        joined = {k: np.concatenate(v, axis=0 if k == "time" else 1) for k, v in series.items()}
        joined = _mask_faulted(joined, fault, all_steps[:len(joined["time"])])
        final = _to_host(_final_members(c, dev_params, integrator), n_members)
        host_carry = _to_host(without_neighbors(c), n_members) if with_carry else None
        return MembersResult(joined, final, host_carry, fault, int(all_steps[done["records"]]), n_devices)


    def keep(_, c, recorded, first_record):
        recorded = _to_host(recorded, n_members)
        steps_of_records = all_steps[first_record + 1:first_record + 1 + chunk]
        for k in series_names:
            series[k].append(np.asarray(recorded[k]))
        series["time"].append(t0 + steps_of_records * config.dt)
        done["records"] = first_record + chunk
        return not np.all(fault_table(c)[:, 0] > 0)

    def checkpoint(c, _):
        if callback is not None:
            callback(result(c, True))

    # an overflow redoes the chunk, every member, from its start with a larger shared list
    dev_carry, _ = run_chunks(
        config, dev_carry, done["records"],
        lambda start: advance_members(start, dev_params, dt_arr, t0_arr, stop_step, **options),
        lambda start, out: place(regrow_neighbors(start, out[0], dev_params, integrator, batched=True)),
        keep, checkpoint, ahead)
    return result(dev_carry, False)
