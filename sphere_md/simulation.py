"""Time integration as one compiled program: ``lax.scan`` over records, each a ``lax.scan`` over steps.

:func:`simulate` is the Python entry point.  It runs the compiled :func:`advance` in chunks (so a long run can
report progress and be checkpointed between chunks) and returns a :class:`SimulationResult` holding the
recorded series (contract.md names), the final State and the run's status.

Run-time guards, cheap enough to leave on, are evaluated every step inside the scan: a non-finite position
or velocity, an overlap deeper than half a diameter, a disk centre outside the band.  The first fault freezes
the carry (later steps keep the pre-fault state), and the host keeps every record up to the fault and marks
the run ``failed: <why> at step <k> (disk <i>)``.

Pairs: ``pairs="all"`` evaluates the contacts over all N^2 pairs; ``pairs="neighbor"`` over an O(N) neighbor list
(:mod:`sphere_md.neighbors`) that the carry holds (``SimCarry.neighbors``).  Inside the scan the list is updated at
every force evaluation, at the positions of that evaluation (the integrator calls the run loop's refresh function
there: rebuilt when a disk has moved more than skin / 2 (1 - 1e-2) since its last build), so no contact is ever
missed, however long a step; the law runs over its contact list (the pairs closer than d_ij + skin / 12, remade from
the list with the same rule at a twelfth of the skin) unless the model has spin.  Every chunk starts with a fresh
build at the chunk's positions, so a chunk's result depends only on the carry (and the list's capacities, which the
carry keeps in ``neighbor_capacity``): a run resumed from a checkpoint, whose list is rebuilt, stays bitwise equal
to the uninterrupted one.  After every chunk the host checks the list's overflow flag; if set, the list is
re-allocated with larger capacities and the chunk is redone from the pre-chunk carry: pairs are never
dropped.  ``pairs="auto"`` (the default) takes all pairs below ``AUTO_NEIGHBOR_MIN_N`` disk slots, where they are
faster (measured: benchmarks/throughput.py, docs/performance.md).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md import capacities, records
from sphere_md import neighbors as nl
from sphere_md.compile_options import RUN_ONCE
from sphere_md.driver import CompileAhead, overflowed, run_chunks, until_fits  # noqa: F401  (re-exported)
from sphere_md.integrators import get_integrator
from sphere_md.integrators.base import positions_of
from sphere_md.params import Params
from sphere_md.program_store import stored_jit
from sphere_md.rotation import ContactHistory, SpinCarry, remap_history
from sphere_md.run_config import (  # noqa: F401  (re-exported)
    AUTO_NEIGHBOR_MIN_N,
    DEFAULT_SKIN,
    PAIRS,
    RunConfig,
    choose_chunk,
    run_config_of,
)
from sphere_md.run_loop import (  # noqa: F401  (the run loop's names, re-exported)
    BARRIER_COMPILER_OPTIONS,
    CAPACITY_FIELDS,
    FAULTS,
    SERIES,
    TRAJECTORY_SERIES,
    KahanSum,
    SimCarry,
    _advance_for,
    _embedded,
    _guard,
    _initial_carry_jit,
    _neighbor_fields,
    _per_disk_leaves,
    _start_jit,
    advance,
    advance_program,
    initial_carry,
    observe,
    recorded_series,
    scan_records,
)
from sphere_md.state import State


def checkpoint_template(state: State, params: Params, integrator: str, spring_slots: int = 0,
                        members: int | None = None) -> SimCarry:
    """The structure, shapes and dtypes (``jax.ShapeDtypeStruct`` leaves) of a checkpointed carry: the SimCarry
    of :func:`initial_carry` at ``state`` (arrays or ShapeDtypeStructs of one run) without its neighbor list.

    With ``params.spin`` the carry also holds the spins and the springs' history, whose length is the list's
    pair capacity at the checkpoint (``spring_slots``: its ``neighbor_capacity[2]``); the list itself is not
    needed.  ``members``: prepend a member axis of that length to every leaf (a sweep's carry).
    """
    plain = dataclasses.replace(params, spin=False)
    carry = jax.eval_shape(lambda s, p: initial_carry(s, p, integrator), state, plain)
    if params.spin:
        n, dtype = state.theta.shape[-1], state.theta.dtype
        spin = SpinCarry(jax.ShapeDtypeStruct((n,), dtype), jax.ShapeDtypeStruct((n,), dtype))
        springs = ContactHistory(jax.ShapeDtypeStruct((spring_slots,), jnp.int32),
                                 jax.ShapeDtypeStruct((spring_slots,), jnp.int32),
                                 jax.ShapeDtypeStruct((spring_slots,), dtype))
        carry = dataclasses.replace(carry, integrator=dataclasses.replace(carry.integrator, spin=spin),
                                    springs=springs)
    if members is not None:
        carry = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((members,) + tuple(x.shape), x.dtype), carry)
    return carry


def spring_slots_of(ds, group: str = "carry") -> int:
    """The springs' history length of a checkpoint in ``ds`` (0 without one): its list's pair capacity."""
    name = f"checkpoint_{group}_neighbor_capacity"
    if name not in ds:
        return 0
    return int(np.asarray(ds[name].values).reshape(-1, CAPACITY_FIELDS).max(axis=0)[2])


# ------------------------------------------------------------------------------------- the neighbor list, host side
def resolve_pairs(pairs: str, n_slots: int, spin: bool = False) -> str:
    """"all" or "neighbor" for a ``pairs`` option ("auto": the list from AUTO_NEIGHBOR_MIN_N disk slots on, and
    always with ``spin``, whose tangential springs live on the list's pairs)."""
    if pairs not in PAIRS:
        raise ValueError(f"pairs must be one of {', '.join(PAIRS)}, got {pairs!r}")
    if spin:
        if pairs == "all":
            raise ValueError("the model with spin needs the neighbor list: use pairs='auto' or 'neighbor'")
        return "neighbor"
    if pairs == "auto":
        return "neighbor" if n_slots >= AUTO_NEIGHBOR_MIN_N else "all"
    return pairs


@functools.partial(jax.jit, static_argnames=("integrator", "batched"), compiler_options=RUN_ONCE)
def _positions_jit(integrator_carry, params, integrator, batched=False):
    """(positions, active, diameter) of an integrator carry (each with a member axis when ``batched``)."""
    integ = get_integrator(integrator)

    def one(c, p):
        state = integ.to_state(c, p)
        return positions_of(integ, c, p), state.active, state.diameter

    return jax.vmap(one)(integrator_carry, params) if batched else one(integrator_carry, params)


@stored_jit(static_argnames=("integrator",), compiler_options=RUN_ONCE)
def _state_jit(integrator_carry, params, integrator):
    """The State of an integrator carry, as one program (eagerly its chart is ~20 small ops, each compiled once
    and dispatched at every chunk's result)."""
    return get_integrator(integrator).to_state(integrator_carry, params)


_embedded_jit = jax.jit(_embedded, compiler_options=RUN_ONCE)


@functools.partial(jax.jit, static_argnames=("batched",), compiler_options=RUN_ONCE)
def _remap_springs(history, nbrs, batched):
    def one(h, nb):
        return remap_history(h, nb, nb.idx.shape[0])

    return jax.vmap(one)(history, nbrs) if batched else one(history, nbrs)


def _with_list(carry: SimCarry, nbrs, batched: bool) -> SimCarry:
    dtype = carry.neighbor_skin.dtype
    if carry.springs is not None and nbrs is not None and carry.springs.pair_i.shape != nbrs.pair_i.shape:
        # a list of another size (allocated, re-allocated): the springs move onto its pairs before the scan
        carry = dataclasses.replace(carry, springs=_remap_springs(carry.springs, nbrs, batched))
    capacity, skin = _neighbor_fields(nbrs, dtype)
    if nbrs is not None:
        skin = jnp.asarray(nbrs.skin, dtype)
    if batched:
        members = carry.neighbor_capacity.shape[0]
        capacity = jnp.broadcast_to(capacity, (members, CAPACITY_FIELDS))
        skin = jnp.broadcast_to(skin, (members,))
    return dataclasses.replace(carry, neighbors=nbrs, neighbor_capacity=capacity, neighbor_skin=skin)


def attach_neighbors(carry: SimCarry, params: Params, integrator: str, mode: str, skin: float = DEFAULT_SKIN,
                     batched: bool = False) -> SimCarry:
    """``carry`` with a neighbor list allocated at its positions (``mode`` "neighbor") or with none ("all").

    Host side.  When the carry already names capacities (``neighbor_capacity``, e.g. from a checkpoint) the
    list gets exactly those and the stored skin, so the resumed run has the shapes of the uninterrupted one.
    ``batched``: the carry and params have a leading member axis (capacities shared by the members).
    """
    if mode == "all":
        return _with_list(carry, None, batched)
    pos, active, diameter = _positions_jit(carry.integrator, params, integrator, batched)
    stored = nl.Capacities.from_array(carry.neighbor_capacity)
    if stored.row > 0:
        # a checkpoint of an older version may lack the later capacities (0): those are measured again
        nbrs = nl.allocate(pos, active, diameter, params, skin=float(np.max(np.asarray(carry.neighbor_skin))),
                           cell_capacity=stored.cell, max_neighbors=stored.row, max_pairs=stored.pairs or None,
                           max_contacts=stored.contacts or None, max_walls=stored.walls or None)
    else:
        nbrs = nl.allocate(pos, active, diameter, params, skin=skin)
    return _with_list(carry, nbrs, batched)


def regrow_neighbors(before: SimCarry, overflowed_carry: SimCarry, params: Params, integrator: str,
                     batched: bool = False) -> SimCarry:
    """The pre-chunk carry ``before`` with a list large enough for what the overflowed chunk met."""
    pos, active, diameter = _positions_jit(before.integrator, params, integrator, batched)
    return _with_list(before, nl.reallocate(overflowed_carry.neighbors, pos, active, diameter, params), batched)


def without_neighbors(carry: SimCarry) -> SimCarry:
    """The checkpoint form of a carry: the list dropped (it is rebuilt on resume), its capacities kept."""
    return dataclasses.replace(carry, neighbors=None)


@dataclasses.dataclass
class SimulationResult:
    """What a run returns: the series (numpy, by contract.md name), the final State, and the status.

    ``series['time']`` holds the record times; the other entries of ``series`` are the SERIES names (and,
    with ``trajectory=True``, ``trajectory_theta``/``trajectory_phi`` and the velocities
    ``trajectory_v_theta``/``trajectory_v_phi`` of shape (time, particle)).
    ``status`` is "complete", "running" (a checkpoint), or "failed: <why>".  ``carry`` is the exact
    checkpoint from which :func:`simulate` can continue (without its neighbor list, which a continuation rebuilds).
    """

    series: dict
    final_state: State
    status: str
    params: Params
    options: dict
    carry: SimCarry | None = None
    fault: dict | None = None
    neighbor_stats: dict | None = None


def simulate(params: Params, state: State, *, steps: int = 10000, dt: float = 1e-3, record_every: int = 100,
             integrator: str = "verlet", t0: float = 0.0, trajectory: bool = False, guards: bool = True,
             chunk_steps: int = 20000, callback: Callable[[SimulationResult], Any] | None = None,
             carry: SimCarry | None = None, previous: dict | None = None, pairs: str = "auto",
             skin: float = DEFAULT_SKIN, config: RunConfig | None = None) -> SimulationResult:
    """Integrate ``state`` for ``steps`` steps of ``dt``, recording every ``record_every`` steps.

    Records at t0, after every ``record_every`` steps and at the last step (``steps`` need not be a multiple of
    ``record_every``; ``steps=0`` records t0 alone: sphere_md.records): kinetic, potential (gravity + contact + wall),
    total energy, the cumulative dissipated and injected work, contact count, L_z and its rigid-rotation KE.
    The run goes in chunks of about ``chunk_steps`` steps (one compiled function for all of them);
    ``callback(result_so_far)`` is called after each chunk (progress, checkpoints).  To continue a run pass
    the checkpoint ``carry`` and the ``previous`` series of the result it came from.
    ``params`` and ``state`` should share one float dtype (float32 by default, float64 with jax x64).
    ``pairs``: "all" (the N^2 pair loop), "neighbor" (the O(N) neighbor list with Verlet ``skin`` [d]) or "auto"
    (the faster of the two for this N: the list from AUTO_NEIGHBOR_MIN_N disks on); results agree to round-off.
    ``config``: the run options (steps .. skin) as one :class:`sphere_md.RunConfig` instead of keywords.
    The choice made is ``result.options["pairs"]``; ``result.neighbor_stats["redone_chunks"]`` counts the
    chunks redone after a neighbor-list overflow, ``["builds"]`` the list's builds (one per chunk and one per
    rebuild) during this call (diagnostics only: not written to files, so a resumed run's file stays equal).
    """
    config = run_config_of(config, steps=steps, dt=dt, record_every=record_every, integrator=integrator, t0=t0,
                           trajectory=trajectory, guards=guards, chunk_steps=chunk_steps, pairs=pairs, skin=skin)
    dtype = state.theta.dtype
    given_params = params
    params = params.astype(dtype)
    mode = resolve_pairs(config.pairs, int(state.theta.shape[-1]), params.spin)
    integrator, record_every, t0 = config.stepper, config.record_every, config.t0
    options = dict(steps=config.steps, dt=config.dt, record_every=record_every, integrator=integrator.name, t0=t0,
                   pairs=mode)
    stats = dict(redone_chunks=0, builds=0)
    dt_arr, t0_arr = jnp.asarray(config.dt, dtype), jnp.asarray(t0, dtype)
    # traced, so that every run length shares one program; the last record closes at this step (sphere_md.records)
    stop_step = jnp.asarray(config.steps)
    all_steps = config.record_steps
    chunk = config.chunk_records
    outcome = dict(status="complete", fault=None)
    chunk_options = dict(integrator=integrator, n_records=chunk, record_every=record_every,
                         trajectory=config.trajectory, guards=config.guards, stop_step=stop_step)
    ahead = None
    if carry is None:
        nbrs = None
        if mode == "neighbor":
            pos, _ = _embedded_jit(state, params)
            # sized for the pile the run can reach (sphere_md.capacities), so that the run loop compiles once
            nbrs = capacities.allocate(pos, state, params, config.skin)
        if config.n_records > 0:
            start_shape = _start_jit.eval_shape(state, params, integrator, t0, nbrs, config.trajectory)[0]
            ahead = CompileAhead(advance_program(), start_shape, params, dt_arr, t0_arr, **chunk_options)
        carry, first = _start_jit(state, params, integrator, t0, nbrs, config.trajectory)
        first = jax.device_get(first)
        series = {k: [np.asarray(v)[None]] for k, v in first.items()}
        series["time"] = [np.array([t0])]
    else:
        series = {k: [np.asarray(v)] for k, v in previous.items()}
        carry = attach_neighbors(carry, params, integrator, mode, config.skin)

    def advance_chunk(start):
        return advance(start, params, dt_arr, t0_arr, **chunk_options)

    def keep(before, carry, recorded, first_record):
        recorded = jax.device_get(recorded)
        if carry.neighbors is not None:
            stats["builds"] += int(carry.neighbors.n_builds) - int(before.neighbors.n_builds)
        steps_of_records = all_steps[first_record:first_record + chunk]
        fault_code = int(carry.fault)
        kept = int(np.sum(steps_of_records < int(carry.fault_step))) if fault_code else chunk
        for k, v in recorded.items():
            series[k].append(np.asarray(v)[:kept])
        series["time"].append(t0 + steps_of_records[:kept] * config.dt)
        if fault_code:
            fault = dict(code=fault_code, step=int(carry.fault_step), disk=int(carry.fault_disk),
                         reason=FAULTS[fault_code])
            outcome.update(fault=fault, status=f"failed: {FAULTS[fault_code]} at step {fault['step']} "
                                               f"(disk {fault['disk']})")
        return not fault_code

    def checkpoint(carry, _):
        if callback is not None:
            callback(_result(series, carry, params, given_params, integrator, "running", options, None, stats))

    carry, stats["redone_chunks"] = run_chunks(
        config, carry, records.records_done(int(carry.step), record_every), advance_chunk,
        lambda start, out: regrow_neighbors(start, out[0], params, integrator), keep, checkpoint, ahead)
    return _result(series, carry, params, given_params, integrator, outcome["status"], options, outcome["fault"],
                   stats)


def _result(series, carry, params, given_params, integrator, status, options, fault, stats=None) -> SimulationResult:
    joined = {k: np.concatenate(v) for k, v in series.items()}
    final = jax.device_get(_state_jit(carry.integrator, params, integrator))
    return SimulationResult(joined, final, status, given_params, dict(options), without_neighbors(carry), fault,
                            dict(stats or {}))
